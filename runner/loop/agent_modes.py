"""The agent modes of a closed-loop run (``mbappe run --agents``), without the simulation's
imports so the command line can list them.

- ``non-reactive``: the logged agents replayed (CLS-NR);
- ``reactive``: SUMO drives them from their logged state on (CLS-R);
- ``reactive:assertive`` / ``reactive:cautious``: reactive, every vehicle SUMO drives given that
  driver profile (``AGENT_PROFILES``), as interPlan's assertive and cautious agents.
"""

from __future__ import annotations

# Driver profiles of reactive agents, as interPlan's assertive and cautious agents: SUMO vType
# parameters set on every vehicle SUMO drives (docs/runner.md, "Agent profiles"). Keys are
# libsumo.vehicletype setters, or model parameters (laneChangeModel.* / junctionModel.*).
AGENT_PROFILES: dict[str, dict[str, float]] = {
    # short headways and gaps, faster, pushes into gaps and onto priority roads
    "assertive": {"tau": 0.6, "minGap": 1.0, "accel": 2.6, "speedFactor": 1.15,
                  "laneChangeModel.lcAssertive": 5.0, "laneChangeModel.lcCooperative": 0.1,
                  "laneChangeModel.lcSpeedGain": 2.0, "laneChangeModel.lcImpatience": 1.0,
                  "junctionModel.jmTimegapMinor": 0.5, "junctionModel.jmIgnoreKeepClearTime": 0.0},
    # long headways and gaps, slower, yields and lets others in
    "cautious": {"tau": 1.8, "minGap": 3.0, "accel": 1.2, "speedFactor": 0.85,
                 "laneChangeModel.lcAssertive": 0.5, "laneChangeModel.lcCooperative": 1.0,
                 "laneChangeModel.lcSpeedGain": 0.3, "junctionModel.jmTimegapMinor": 2.0},
}
AGENT_MODES = ("non-reactive", "reactive", *(f"reactive:{name}" for name in AGENT_PROFILES))
