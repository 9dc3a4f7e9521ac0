"""``mbappe bench metrics`` prints its figures (no timing is asserted)."""

from __future__ import annotations

import json

from runner.cli.main import main


def test_bench_metrics_json(capsys):
    assert main(["bench", "metrics", "--agents", "5", "--repeats", "1", "--format", "json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["benchmark"] == "metrics" and result["ticks"] == 151 and result["agents"] == 5
    assert result["min_s"] <= result["median_s"] <= result["max_s"]
    assert 0.0 <= result["score"] <= 1.0


def test_bench_metrics_text(capsys):
    assert main(["bench", "metrics", "--agents", "0", "--repeats", "1"]) == 0
    assert "151-tick history with 0 agents" in capsys.readouterr().out
