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
    pub = tmp_path / "results"
    argv = ["--plan", str(plan), "--recipe", "paper", "--steps", "128", "--n-envs", "2",
            "--episodes", "2", "--out", str(out), "--publish", str(pub)]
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
    # the published report: the same cells, the paper's value beside ours, pictures, curves
    report = json.loads((pub / "policies.json").read_text())["rows"]
    assert sorted(r["cell"] for r in report) == sorted(r["cell"] for r in rows)
    orange = next(r for r in report if r["task"] == "PlaceOrange")
    assert orange["paper_sr"] == 1.0 and orange["policy_robust_sr"] == ok["policy_robust_sr"]
    assert orange["diff_vs_paper"] == orange["policy_robust_sr"] - 1.0
    failed = 2 - round(2 * orange["policy_robust_sr"])
    assert sum(sum(v.values()) for v in orange["policy_fail_phases"].values()) >= failed
    with open(pub / "policies.csv") as fh:
        assert [r["cell"] for r in csv.DictReader(fh)] == [r["cell"] for r in report]
    text = (pub / "policies.md").read_text()
    assert "Placing orange" in text and "Cells that errored" in text
    for png in ("policies_heatmap.png", "policies_ablation.png"):
        assert (pub / png).stat().st_size > 10_000
    assert (pub / "policies_curves" / f"{orange['cell']}_curve.csv").is_file()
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


def _state(task, hand, ref, robust, nominal=1.0):
    res = {"success_rate": robust, "mean_frames": 100.0, "reference_frames": 100.0,
           "e_r_rad": 0.1, "e_t_m": 0.005, "episode_frames": [50, 100, 100],
           "fail_phases": {"lift": {"object_pos": 2}}}
    return {"cell": f"{task}-{hand}__{ref}__grouped", "env_id": f"V2P/{task}-{hand}-v0",
            "reference": ref, "recipe": "grouped", "steps": 1000, "seed": 0, "status": "done",
            "results": {"policy_nominal": {**res, "success_rate": nominal},
                        "policy_robust": res, "replay_nominal": {**res, "success_rate": 0.0},
                        "replay_robust": {**res, "success_rate": 0.0}}}


def test_report_puts_the_papers_values_beside_ours():
    report = load_recipe("policy_report")
    rows = [report.cell_row(_state("StackBlocks", "XHand", "full", 0.9)),
            report.cell_row(_state("PourCup", "XHand", "full", 0.5, nominal=0.0)),
            report.cell_row(_state("StackBlocks", "Shadow", "full", 0.4)),
            report.cell_row(_state("Hammer", "Shadow", "full", 0.2))]
    assert [r["paper_sr"] for r in rows] == [0.99, 0.92, 0.74, None]
    md = report.markdown(rows, {"recipe": "grouped", "steps": 1000, "seed": 0, "n_cells": 64})
    # ours, the ✓ of a nominal success, the replay in brackets, the paper, the difference
    assert "| Stacking Blocks | · | 0% | · | 0% | · | 68% | 90% ✓ [0%] | 99% | -9 |" in md
    # XHand's average over the two done cells, against the paper's average of the same two
    assert "70% (n=2) | 96%" in md
    # Hammer is outside the paper's multi-embodiment table: no paper value
    assert "Hammering (not in the paper's table)" in md
    assert "not all cells done" in md
    assert "`object_pos` in lift (4 of 4)" in md  # XHand's sentence, from its two cells
