"""Rotations, rigid transforms and geodetic frames: the one place that converts (docs/conventions.md)."""
