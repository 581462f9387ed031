"""Observers of a run: the Rerun recording (with its blueprint), the live terminal view, and plots."""
