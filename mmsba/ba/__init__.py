"""Calibration-field bundle adjustment on Ceres (pycolmap + pyceres): see docs/ba.md.

Main entry points: :func:`run_field_ba` (start values → snooped adjustment → check points),
:func:`adjust` (one weighted adjustment), :func:`write_field_ba` (output files),
:func:`field_data_from_project` (project folder → :class:`FieldData`), :func:`read_bal`.
"""

from mmsba.ba.adjust import AdjustmentResult, AdjustOptions, IntrinsicsGroups, adjust, solve_only
from mmsba.ba.bal import read_bal
from mmsba.ba.pipeline import FieldBAOptions, FieldBAResult, run_field_ba
from mmsba.ba.problem import FieldData, ImageSpec, Observations, PointSpec
from mmsba.ba.project import field_data_from_project
from mmsba.ba.report import write_field_ba

__all__ = [
    "AdjustOptions",
    "AdjustmentResult",
    "FieldBAOptions",
    "FieldBAResult",
    "FieldData",
    "ImageSpec",
    "IntrinsicsGroups",
    "Observations",
    "PointSpec",
    "adjust",
    "field_data_from_project",
    "read_bal",
    "run_field_ba",
    "solve_only",
    "write_field_ba",
]
