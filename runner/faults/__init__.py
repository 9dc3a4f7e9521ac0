"""Fault injection for the harness: planners that fail on purpose (``planners``) and the soak
that runs thousands of them through both back ends, killed and resumed (``soak``)."""
