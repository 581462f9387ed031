"""Missions: the YAML schema of a route run, its loader, the runner and the run summary."""
