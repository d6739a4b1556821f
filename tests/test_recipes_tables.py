"""recipes/tables.py: two tiny cells, resume skips finished ones, errors are recorded."""

from __future__ import annotations

import csv
import json

from recipe_modules import load_recipe


def _tables():
    return load_recipe("tables")


def test_table_builder_runs_resumes_and_records_errors(tmp_path):
    tables = _tables()
    plan = tmp_path / "plan.yml"
    plan.write_text("- {env_id: V2P/PlaceOrange-XHand-v0, reference: full}\n"
                    f"- {{env_id: V2P/StackBlocks-XHand-v0, reference: {tmp_path}/nope.npz}}\n")
    out = tmp_path / "tab"
    argv = ["--plan", str(plan), "--recipe", "paper", "--steps", "128", "--n-envs", "2",
            "--episodes", "2", "--out", str(out)]
    assert tables.main(argv) == 0
    rows = json.loads((out / "policies.json").read_text())["rows"]
    assert [r["status"] for r in rows] == ["done", "error"]
    assert "nope.npz" in rows[1]["error"]  # the train.py error line, kept
    ok = rows[0]
    assert ok["policy_nominal_sr"] in (0.0, 1.0) and 0 <= ok["policy_robust_sr"] <= 1
    assert ok["replay_nominal_frames"] > 0 and ok["reference_frames"] == 168
    # the three outputs agree
    with open(out / "policies.csv") as fh:
        table = list(csv.DictReader(fh))
    assert [r["cell"] for r in table] == [r["cell"] for r in rows]
    assert float(table[0]["policy_robust_sr"]) == ok["policy_robust_sr"]
    md = (out / "policies.md").read_text()
    assert "V2P/PlaceOrange-XHand-v0" in md and "error" in md
    # resume: the finished cell is skipped (its state untouched), the failed one is retried
    cell = out / "cells" / rows[0]["cell"] / "cell.json"
    before = cell.read_text()
    assert tables.main(argv) == 0
    assert cell.read_text() == before


def test_every_recipe_variant_is_a_valid_train_command():
    tables, train = _tables(), load_recipe("train")
    variants = tables.load_variants(tables.RECIPES / "variants.yml")
    assert {"paper", "grouped", "grouped_frame0", "grouped_assist"} <= set(variants)
    for name, flags in variants.items():
        config = train.resolve_config(train.parse_args(
            ["--env", "V2P/PourCup-XHand-v0", *flags]))
        assert config["env_id"] == "V2P/PourCup-XHand-v0", name
    assist = train.resolve_config(train.parse_args(
        ["--env", "V2P/PourCup-XHand-v0", *variants["grouped_assist"]]))
    assert assist["env_kwargs"]["assist_steps"] == 500000
