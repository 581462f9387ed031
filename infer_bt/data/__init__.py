"""Demonstration episodes on disk: the format, collection, and loading."""
