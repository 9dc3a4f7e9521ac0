"""The options table of docs/mbappe.md is the one the code generates, and every option has a help."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest

from mbappe.mcts.config import PRESETS, MctsConfig, option_help
from mbappe.planners.options_doc import (
    BEGIN,
    END,
    main,
    planner_options,
    replace_table,
    rows,
    table,
    table_in,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "mbappe.md"


def test_the_options_table_in_docs_mbappe_is_the_generated_one():
    text = DOC.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    assert table_in(text) == table(), (
        "docs/mbappe.md's options table is not what the code gives: "
        "run python -m mbappe.planners.options_doc --write docs/mbappe.md"
    )


def test_every_option_has_a_one_line_help():
    helps = option_help()
    assert list(helps) == [f.name for f in fields(MctsConfig)]
    missing = [name for name, text in helps.items() if not text.strip()]
    assert not missing, f"MctsConfig fields without metadata['help']: {missing}"
    planner = planner_options()
    assert set(planner) == {"predictor", "seed", "predictor_checkpoint"}
    assert all(text.strip() for _, text in planner.values())
    assert all("\n" not in text for text in [*helps.values(), *(t for _, t in planner.values())])


def test_every_option_and_every_preset_value_is_in_the_table():
    names = [r[0].strip("`") for r in rows()]
    assert sorted(names) == sorted({f.name for f in fields(MctsConfig)} | set(planner_options()))
    by_name = {r[0].strip("`"): r for r in rows()}
    # a value a preset sets over the paper's is shown in bold in that preset's column
    for preset, column in (("default", 1), ("reference", 3)):
        config = MctsConfig.from_options(preset=preset)
        for key in PRESETS[preset]:
            differs = getattr(config, key) != getattr(MctsConfig(), key)
            assert by_name[key][column].startswith("**") == differs, (preset, key)


def test_write_replaces_only_what_lies_between_the_markers(tmp_path, capsys):
    doc = tmp_path / "doc.md"
    doc.write_text(f"# head\n\n{BEGIN}\nold table\n{END}\n\ntail\n")
    assert main(["--check", str(doc)]) == 1
    assert main(["--write", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith(f"# head\n\n{BEGIN}\n") and text.endswith(f"{END}\n\ntail\n")
    assert table_in(text) == table()
    assert main(["--check", str(doc)]) == 0
    with pytest.raises(ValueError):
        replace_table("no markers", table())
