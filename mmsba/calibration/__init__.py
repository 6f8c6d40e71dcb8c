"""Lever-arm and boresight calibration of each camera relative to the IMU body frame."""
