"""The recipe scripts' one error policy (issue 24): a user error prints ONE line naming the
argument or file, the expected and the received value, exits 2, shows no traceback (unless
``--debug``) and writes nothing. In-process calls of ``main`` plus a few real processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from recipe_modules import RECIPES
from recipe_modules import load_recipe as _load

ENV_ID = "V2P/PlaceOrange-XHand-v0"




def _one_line_error(capsys, script: str, *needles: str) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.count("\n") == 0, f"not one line:\n{captured.err}"
    assert err.startswith(f"{script}: error: "), err
    assert "Traceback" not in captured.err + captured.out
    for needle in needles:
        assert needle in err, (needle, err)
    return err


@pytest.fixture(scope="module")
def sb3_zip(tmp_path_factory) -> Path:
    """A real (small) SB3 PPO archive."""
    from stable_baselines3 import PPO

    path = tmp_path_factory.mktemp("model") / "model.zip"
    PPO("MlpPolicy", "Pendulum-v1", n_steps=16, batch_size=16, device="cpu",
        policy_kwargs={"net_arch": [4]}).save(path)
    return path


# ---------------------------------------------------------------- train.py
@pytest.mark.parametrize(("flags", "needles"), [
    (["--env", "V2P/Nope-v0"], ["--env", "'V2P/Nope-v0'", "registered id"]),
    (["--env", "V2P/PlaceOrange-Xhand-v0"], ["did you mean V2P/PlaceOrange-XHand-v0"]),
    (["--env", ENV_ID, "--timesteps", "0"], ["--timesteps", ">= 1", "'0'"]),
    (["--env", ENV_ID, "--timesteps", "-5"], ["--timesteps", ">= 1", "'-5'"]),
    (["--env", ENV_ID, "--timesteps", "1e5x"], ["--timesteps", "an integer", "'1e5x'"]),
    (["--env", ENV_ID, "--n-envs", "0"], ["--n-envs", ">= 1", "'0'"]),
    (["--env", ENV_ID, "--seed", "-1"], ["--seed", ">= 0", "'-1'"]),
    (["--env", ENV_ID, "--residual-scale", "nan"], ["--residual-scale", "finite", "'nan'"]),
    (["--env", ENV_ID, "--residual-scale", "-1"], ["--residual-scale", "> 0", "'-1'"]),
    (["--env", ENV_ID, "--log-std-init", "inf"], ["--log-std-init", "finite", "'inf'"]),
    (["--env", ENV_ID, "--checkpoint-every", "-1"], ["--checkpoint-every", "'-1'"]),
    (["--env", ENV_ID, "--n-envs", "1", "--n-steps", "1"], ["--n-steps x --n-envs", "got 1"]),
    (["--env", ENV_ID, "--base", "missing.zip"], ["--base", "'missing.zip'", "no such file"]),
    (["--env", "V2P/Imitate-XHand-v0", "--base", "x.zip"], ["--base", "imitator"]),
    (["--env", ENV_ID, "--reference", "nope"], ["--reference", "gt", "'nope'"]),
    (["--env", ENV_ID, "--reference", "nope.npz"], ["--reference", "no such file"]),
    (["--env", ENV_ID, "--bogus", "1"], ["unrecognized arguments: --bogus"]),
    (["--timesteps", "100"], ["--env", "a registered id"]),
])
def test_train_bad_argument(tmp_path, capsys, flags, needles):
    train = _load("train")
    out = tmp_path / "run"
    assert train.main([*flags, "--out", str(out)]) == 2
    _one_line_error(capsys, "train.py", *needles)
    assert not out.exists()  # nothing written


def _fake_run(run: Path, steps: int = 128) -> None:
    """A run folder with a config and one complete (fake) checkpoint."""
    checkpoint = _load("checkpoint")
    ckpt = run / "checkpoints" / f"step_{steps}"
    ckpt.mkdir(parents=True)
    (ckpt / "model.zip").write_bytes(b"m")
    checkpoint.write_manifest(ckpt, {"env_steps": steps, "iteration": steps // 64})
    (run / "config.json").write_text(json.dumps({"env_id": ENV_ID, "n_envs": 2,
                                                 "ppo": {"n_steps": 32}}))


def test_train_refuses_to_overwrite_a_run(tmp_path, capsys):
    train = _load("train")
    run = tmp_path / "run"
    _fake_run(run)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert train.main(["--env", ENV_ID, "--out", str(run)]) == 2
    _one_line_error(capsys, "train.py", "--out", "--resume", str(run), "holds config.json")
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize(("flags", "needles"), [
    (["--timesteps", "64"], ["--timesteps", ">= 128", "64"]),
    (["--n-envs", "4"], ["--n-envs", "no value with --resume", "4"]),
    (["--env", "V2P/Hammer-XHand-v0"], ["--env", ENV_ID, "'V2P/Hammer-XHand-v0'"]),
])
def test_train_resume_bad_argument(tmp_path, capsys, flags, needles):
    train = _load("train")
    run = tmp_path / "run"
    _fake_run(run)
    before = sorted(run.rglob("*"))
    assert train.main(["--out", str(run), "--resume", *flags]) == 2
    _one_line_error(capsys, "train.py", *needles)
    assert sorted(run.rglob("*")) == before


def test_train_resume_needs_a_run(tmp_path, capsys):
    train = _load("train")
    assert train.main(["--out", str(tmp_path / "none"), "--resume"]) == 2
    _one_line_error(capsys, "train.py", "--out", "config.json")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "config.json").write_text(json.dumps({"env_id": ENV_ID}))
    assert train.main(["--out", str(tmp_path / "empty"), "--resume"]) == 2
    _one_line_error(capsys, "train.py", "--out", "complete checkpoint")
    assert train.main(["--resume"]) == 2
    _one_line_error(capsys, "train.py", "--out")


# ---------------------------------------------------------------- evaluate.py
def test_evaluate_missing_truncated_or_foreign_model(tmp_path, capsys, sb3_zip):
    evaluate = _load("evaluate")
    out = tmp_path / "eval"
    assert evaluate.main([str(tmp_path / "nope.zip"), "--out", str(out)]) == 2
    _one_line_error(capsys, "evaluate.py", "model", "nope.zip", "no such file")
    truncated = tmp_path / "truncated" / "model.zip"
    truncated.parent.mkdir()
    data = sb3_zip.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    assert evaluate.main([str(truncated.parent), "--env", ENV_ID, "--out", str(out)]) == 2
    _one_line_error(capsys, "evaluate.py", "model", str(truncated), "truncated or corrupt")
    text = tmp_path / "text.zip"
    text.write_text("not a model\n")
    assert evaluate.main([str(text), "--env", ENV_ID, "--out", str(out)]) == 2
    _one_line_error(capsys, "evaluate.py", "SB3 model .zip", "text.zip")
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as archive:
        archive.writestr("data", "{}")
    assert evaluate.main([str(other), "--env", ENV_ID, "--out", str(out)]) == 2
    _one_line_error(capsys, "evaluate.py", "other.zip", "no policy.pth")
    # a complete archive of another env's policy: SB3 loads it; evaluate reports no env id
    assert evaluate.main([str(sb3_zip), "--out", str(out)]) == 2
    _one_line_error(capsys, "evaluate.py", "--env", "config.json")
    assert not out.exists()


@pytest.mark.parametrize(("flags", "needles"), [
    (["--episodes", "0"], ["--episodes", ">= 1", "'0'"]),
    (["--episodes", "-1"], ["--episodes", "'-1'"]),
    (["--env", "V2P/Nope-v0"], ["--env", "'V2P/Nope-v0'"]),
])
def test_evaluate_bad_argument(tmp_path, capsys, sb3_zip, flags, needles):
    evaluate = _load("evaluate")
    assert evaluate.main([str(sb3_zip), *flags, "--out", str(tmp_path / "eval")]) == 2
    _one_line_error(capsys, "evaluate.py", *needles)
    assert not (tmp_path / "eval").exists()


# ---------------------------------------------------------------- plot.py, demo.py
def test_plot_and_demo_bad_arguments(tmp_path, capsys):
    plot, demo = _load("plot"), _load("demo")
    png = tmp_path / "c.png"
    assert plot.main([str(tmp_path / "norun"), "-o", str(png)]) == 2
    _one_line_error(capsys, "plot.py", "run", "norun", "curve.csv")
    run = tmp_path / "run"
    run.mkdir()
    (run / "curve.csv").write_text("env_steps,success_rate,ep_return\n64,0,1\n")
    assert plot.main([str(run), "-o", str(png), "--label", "a", "b"]) == 2
    _one_line_error(capsys, "plot.py", "--label", "1 labels", "2")
    assert plot.main([str(run), "-o", str(tmp_path / "c.txt")]) == 2
    _one_line_error(capsys, "plot.py", "--output", "c.txt")
    assert not png.exists()
    assert demo.main(["-o", str(tmp_path / "demo"), "--timesteps", "0"]) == 2
    _one_line_error(capsys, "demo.py", "--timesteps", "'0'")
    assert demo.main(["-o", str(tmp_path / "demo"), "--env", "V2P/Nope-v0"]) == 2
    _one_line_error(capsys, "demo.py", "--env", "'V2P/Nope-v0'")
    assert not (tmp_path / "demo").exists()


# ---------------------------------------------------------------- real processes
def _script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(RECIPES / name), *args], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "MUJOCO_GL": "egl"})


def test_processes_exit_2_with_one_line_and_debug_shows_the_traceback(tmp_path, sb3_zip):
    done = _script("train.py", "--env", ENV_ID, "--timesteps", "0", "--out", str(tmp_path / "r"))
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert done.stderr.startswith("train.py: error: argument --timesteps: expected an integer")
    truncated = tmp_path / "model.zip"
    truncated.write_bytes(sb3_zip.read_bytes()[:1000])
    done = _script("evaluate.py", str(truncated), "--env", ENV_ID)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "Traceback" not in done.stderr and str(truncated) in done.stderr
    done = _script("evaluate.py", str(truncated), "--env", ENV_ID, "--debug")
    assert done.returncode == 1 and "Traceback" in done.stderr and "UsageError" in done.stderr
    assert not (tmp_path / "r").exists() and not (tmp_path / "eval").exists()
