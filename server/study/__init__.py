"""Offline: the study simulator, a session log as CSV (``pihr export``) and the paper's kind of
results (``pihr report``)."""
