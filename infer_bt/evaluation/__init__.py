"""Evaluations that drive the simulator end to end (closed loop)."""
