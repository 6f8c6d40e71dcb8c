"""The adjustment core shared by every estimator (field BA, one-step calibration, BAL):

- :mod:`~mmsba.adjust.blocks`: parameter blocks and manifolds (pycolmap builds the pose blocks),
  self-calibration groups, held-constant parameters;
- :mod:`~mmsba.adjust.residuals`: one residual kind per measurement type (C++ costs where they fit);
- :mod:`~mmsba.adjust.datum`: minimal datum and inner constraints;
- :mod:`~mmsba.adjust.solve`: Ceres solver options;
- :mod:`~mmsba.adjust.stats`: σ0, covariances and redundancy numbers by one Schur-complement step;
- :mod:`~mmsba.adjust.tangent`: the pose blocks' tangent space and Jacobians of EOPs and pose errors;
- :mod:`~mmsba.adjust.degenerate`: normal equations the data do not determine.

An estimator builds a reconstruction, lets :func:`~mmsba.adjust.blocks.pose_problem` create the Ceres
problem, adds its residual groups, solves and calls :func:`~mmsba.adjust.stats.block_stats` once.
"""
