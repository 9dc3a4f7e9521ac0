"""MBAPPE: Monte-Carlo tree search planning guided by a prior, on SUMO maps.

This package is the planning library. It never imports SUMO's simulation (libsumo/traci):
it sees only ``mbappe.types.Observation`` and a ``mbappe.map.RoadMap`` read with sumolib.
"""

__version__ = "0.1.0"
