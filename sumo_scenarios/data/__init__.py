"""Real SUMO scenarios shipped with the project (package data, so an installed wheel has them).

- ``bologna_acosta/``: the Andrea Costa district of Bologna (network, lights, bus stops, the
  calibrated demand of one evening peak hour), from the SUMO team's ``DLR-TS/sumo-scenarios``;
  its demand starts at t = 0.
- ``wildau/``: the town of Wildau (network and counted flows, 15:00-16:00; its ``run.sumocfg``
  begins at 53,990 s), from SUMO's counting-data tutorial.

``sumo_scenarios.build.REAL_CITIES`` cuts each into 20-minute windows: two for the ``real`` split,
a third for ``test14``.

Both are under the Eclipse Public License 2.0 (the ``LICENSE`` in each folder, with its README),
unchanged from the source: treat them as read-only inputs (imports copy them into the cache).
"""

from __future__ import annotations

from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent

BOLOGNA_DIR = DATA_DIR / "bologna_acosta"
BOLOGNA_SUMOCFG = BOLOGNA_DIR / "run.sumocfg"
BOLOGNA_NET = BOLOGNA_DIR / "acosta_buslanes.net.xml"

WILDAU_DIR = DATA_DIR / "wildau"
WILDAU_SUMOCFG = WILDAU_DIR / "run.sumocfg"
WILDAU_NET = WILDAU_DIR / "Netzmodell2.net.xml"

SHIPPED = {"bologna_acosta": BOLOGNA_DIR, "wildau": WILDAU_DIR}
