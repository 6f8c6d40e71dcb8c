"""Seeded MMS simulator: calibration field, Ladybug-like rig, cart missions, POS errors, measurements."""
