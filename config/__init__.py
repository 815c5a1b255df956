"""Files shipped with pihr: scene files (``scenes/*.toml``) and tracker roles (``trackers/``),
read with ``importlib.resources`` so they are found in a plain install as in a checkout."""
