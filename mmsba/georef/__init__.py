"""Direct georeferencing, the paper's Eq. (1) (docs/dg.md).

- :mod:`mmsba.georef.poses`: ``image_poses`` (world_from_cam per image from the trajectory and
  calibration.json, with 6 x 12 pose Jacobians), ``trajectory_covariance``;
- :mod:`mmsba.georef.intersect`: ``intersect_points`` (linear start + Gauss–Newton, per-ray scale s,
  covariances with correlated trajectory/calibration propagation, chi-square and angle flags);
- :mod:`mmsba.georef.ground`: ``intersect_ground`` (single ray on a plane or height);
- :mod:`mmsba.georef.run`: ``georeference`` / ``run_dg`` (the ``mmsba dg`` run folder);
- :mod:`mmsba.georef.stand_in`: a stand-in calibration.json (truth disturbed by stated sigmas).
"""
