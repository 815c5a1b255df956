"""Tracker backends, pose streamer and bots (issue: clients)."""
