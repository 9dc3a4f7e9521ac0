"""The agent modes of a closed-loop run (``mbappe run --agents``), without the simulation's
imports so the command line can list them.

- ``non-reactive``: the logged agents replayed (CLS-NR);
- ``reactive``: SUMO drives them from their logged state on (CLS-R);
- ``reactive:assertive`` / ``reactive:cautious``: reactive, every vehicle SUMO drives given that
  driver profile (``AGENT_PROFILES``), as interPlan's assertive and cautious agents.
"""

from __future__ import annotations

# Driver profiles of reactive agents, as interPlan's assertive and cautious agents
# (docs/runner.md, "Agent profiles"). Plain keys are libsumo.vehicletype setters, applied to a copy
# of the agent's vType; ``laneChangeModel.*`` keys are set on each driven vehicle
# (libsumo.vehicle.setParameter), because a vType's generic parameter of that name is inert: the
# lane-change model reads its parameters when the vehicle is created, from the vType's attributes
# (checked on SUMO 1.28: a copy with vehicletype.setParameter("laneChangeModel.lcAssertive", "5")
# gives vehicles of lcAssertive 1.00). Junction-model parameters (jmTimegapMinor, ...) cannot be
# set at run time at all (vehicle.setParameter refuses them), so the profiles have none; lcImpatience
# belongs to the sublane model, not LC2013, and is not used either.
AGENT_PROFILES: dict[str, dict[str, float]] = {
    # short headways and gaps, faster, pushes into gaps, never keeps right for its own sake
    "assertive": {"tau": 0.6, "minGap": 1.0, "accel": 2.6, "speedFactor": 1.15,
                  "laneChangeModel.lcAssertive": 5.0, "laneChangeModel.lcCooperative": 0.1,
                  "laneChangeModel.lcSpeedGain": 2.0, "laneChangeModel.lcKeepRight": 0.0},
    # long headways and gaps, slower, yields and lets others in
    "cautious": {"tau": 1.8, "minGap": 3.0, "accel": 1.2, "speedFactor": 0.85,
                 "laneChangeModel.lcAssertive": 0.5, "laneChangeModel.lcCooperative": 1.0,
                 "laneChangeModel.lcSpeedGain": 0.3},
}
AGENT_MODES = ("non-reactive", "reactive", *(f"reactive:{name}" for name in AGENT_PROFILES))
