"""mbappe export sumo: the exported configuration loads in sumo (no gui) and replays the run's
positions and lights exactly (replay.py), and SUMO's own fcd-replay configuration loads."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from runner.export.sumo import export_sumo
from runner.loop.closed_loop import RunConfig, run_scenario
from sumo_scenarios.synthetic import track_from_speeds, write_scenario

STEPS = 171


@pytest.fixture(scope="module")
def run_dir(junction_net, tmp_path_factory):
    """The ego and a lead car drive east through junction C while its light turns red."""
    from mbappe.map.roadmap import RoadMap

    cache = tmp_path_factory.mktemp("export")
    road_map = RoadMap.load(junction_net)
    links = road_map.tls_links("C")
    lane_y = float(road_map.lanes["west_in_1"].shape[-1][1])
    ego = track_from_speeds("ego", (-60.0, lane_y), 0.0, np.full(STEPS, 6.0))
    lead = track_from_speeds("lead", (-40.0, lane_y), 0.0, np.full(STEPS, 6.0))
    states = ["r" * 10 + ("G" if step < 30 else "r") + "r" * (len(links) - 11) for step in range(STEPS)]
    scenario = write_scenario(cache, junction_net, [ego, lead], "ego", ["west_in", "east_out"],
                              lights={"C": states})
    history = run_scenario(scenario, "constant_velocity", RunConfig(max_ticks=40))
    out = cache / "run"
    history.save(out / "histories" / scenario.scenario_id)
    return out, scenario.scenario_id, history


def test_export_replays_the_history_in_sumo(run_dir, tmp_path):
    out, scenario_id, history = run_dir
    files = export_sumo(out, scenario_id, tmp_path / "export")
    env = {**os.environ, "PATH": str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")}
    # SUMO's own configuration (fcd-replay device) loads and runs to the end
    done = subprocess.run(["sumo", "-c", str(files["config"])], capture_output=True, text=True, env=env,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    # the exact replay: every position and light as recorded
    dump = tmp_path / "positions.csv"
    done = subprocess.run([sys.executable, str(files["script"]), "--nogui", "--check", "--dump", str(dump)],
                          capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "max error 0.0" in done.stdout
    sim = pd.read_csv(dump)
    # against the history itself: SUMO reports the front bumper, the history the box centre
    ego = history.ego.assign(id="ego", length=history.ego_length)
    agents = history.agents.assign(id="a_" + history.agents["id"].astype(str))
    ref = pd.concat([ego[["tick", "id", "x", "y", "heading", "length"]],
                     agents[["tick", "id", "x", "y", "heading", "length"]]])
    merged = ref.merge(sim, on=["tick", "id"], suffixes=("", "_sumo"), validate="one_to_one")
    assert len(merged) == len(ref)  # every object at every tick
    centre_x = merged["x_sumo"] - 0.5 * merged["length"] * np.cos(merged["heading"])
    centre_y = merged["y_sumo"] - 0.5 * merged["length"] * np.sin(merged["heading"])
    error = np.hypot(centre_x - merged["x"], centre_y - merged["y"])
    assert error.max() < 0.01
    assert set(merged["id"]) == {"ego", "a_lead"}
    # the light program is the observed sequence: green on link 10 for ticks 0..9, then red
    lights = (tmp_path / "export" / "lights.add.xml").read_text()
    assert 'programID="replay"' in lights and 'duration="1.0"' in lights


def test_export_names_a_missing_history(run_dir, tmp_path):
    from mbappe.errors import MbappeError

    out, _, _ = run_dir
    with pytest.raises(MbappeError, match="no stored history"):
        export_sumo(out, "nope", tmp_path)


def test_replay_script_sets_the_window_size_and_takes_screenshots_on_request(tmp_path):
    """replay.py --window WxH sizes sumo-gui's window (it opened at 550 x 370 before), --screenshot
    DIR asks for one PNG every --every ticks; both are refused where they cannot work."""
    from runner.export import replay_script

    args = replay_script.parser().parse_args(["--window", "1600x1000", "--screenshot", str(tmp_path)])
    command = replay_script.sumo_command(args, "net.net.xml")
    assert command[0] == "sumo-gui"
    assert command[command.index("--window-size") + 1] == "1600,1000"
    assert args.screenshot == str(tmp_path) and args.every == 10
    default = replay_script.sumo_command(replay_script.parser().parse_args([]), "net.net.xml")
    assert default[default.index("--window-size") + 1] == "1280,900"
    assert "--window-size" not in replay_script.sumo_command(
        replay_script.parser().parse_args(["--nogui"]), "net.net.xml")
    with pytest.raises(SystemExit):
        replay_script.parser().parse_args(["--window", "big"])
    assert replay_script.main(["--nogui", "--screenshot", str(tmp_path)]) == 2
