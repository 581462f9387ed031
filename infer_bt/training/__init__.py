"""Fitting what the detectors need: the proximity net and its simulated data, and calibration on nominal frames."""
