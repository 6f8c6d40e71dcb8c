"""Control-point feedback, resection side: body poses with full covariances from control points."""

from mmsba.resection.run import PoseEstimate, Rejection, ResectionResult, ResectOptions, resect_project, run_resect

__all__ = ["PoseEstimate", "Rejection", "ResectionResult", "ResectOptions", "resect_project", "run_resect"]
