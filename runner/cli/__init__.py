"""The ``mbappe`` command line: ``main`` builds the parser from one module per command
(``run``, ``explain``, ``compare``, ``view``, ``export``, ``predictor``, ``study``; ``mbappe
scenarios`` lives in ``sumo_scenarios.cli``, ``mbappe report`` in ``reports.cli``)."""
