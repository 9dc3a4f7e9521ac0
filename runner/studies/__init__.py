"""``mbappe study NAME``: the named sets of runs behind the paper's tables (``definitions``).
The command is ``runner.cli.study``; the report with bootstrap intervals is ``reports.study``."""
