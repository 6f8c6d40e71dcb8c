"""Workflows that chain the stages, each stage reading the previous stage's output files with their
covariances: :mod:`mmsba.pipelines.feedback` (the GNSS-outage workflow with control-point feedback)."""
