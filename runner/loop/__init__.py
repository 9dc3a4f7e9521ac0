"""One scenario in closed loop, one 0.1 s tick at a time: the SUMO session (``sim``), the
observation the planner sees (``observation``), the logged data of the scenario (``logdata``),
what the planner said each tick (``plan_record``), and the loop itself (``closed_loop``)."""
