"""Check-point accuracy reports (docs/dg.md).

- :mod:`mmsba.report.accuracy`: ``check_point_errors``, ``table3`` (the paper's Table 3),
  ``nees_summary``, ``predicted_calibration_sigma``;
- :mod:`mmsba.report.compare`: ``table6`` (the paper's rate of progress and the RMS ratio);
- :mod:`mmsba.report.build`: ``build_report`` (the ``mmsba report`` folder: Markdown, CSV, JSON, HTML);
- :mod:`mmsba.report.plots`, :mod:`mmsba.report.html`, :mod:`mmsba.report.ply` (open3d PLY export and
  guarded offscreen render).
"""
