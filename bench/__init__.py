"""Benchmarks: speed against accuracy, JSON out, ratios against a baseline measured in the same
run. Each module runs as ``python -m pihr.bench.NAME`` (or ``python bench/NAME.py`` in a checkout)."""
