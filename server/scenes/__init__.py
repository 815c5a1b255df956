"""Scenes: the study scenario (pure data), scene files (TOML) and the paper's generated scenes,
and the scene files shipped with pihr (``pihr.config``)."""
