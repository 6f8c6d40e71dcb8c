"""Coded-target measurement: ArUco/AprilTag markers, chessboards and ChArUco boards found in images,
measured to sub-pixel with a sigma from the fit (docs/targets.md)."""
