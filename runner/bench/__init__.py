"""``mbappe bench NAME``: commands that print speed figures (``harness``, ``planner``,
``predictor``, ``tracker``; ``metrics`` lives in ``reports.bench``). docs/benchmarks.md records
them."""
