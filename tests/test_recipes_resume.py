"""Crash-consistent run folders (issue 24): a tiny ``recipes/train.py`` run is stopped by
SIGTERM or SIGKILL at a seeded random point, then ``--resume``d to a larger budget. The run
folder must hold a loadable model whose counters match its checkpoint, curves with strictly
increasing env steps and no temporary files. Subprocesses, 2 envs, a few hundred env steps
after the kill; under a minute in all."""

from __future__ import annotations

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
ENV_ID = "V2P/PlaceOrange-XHand-v0"
N_ENVS, N_STEPS = 2, 32
ROLLOUT = N_ENVS * N_STEPS  # env steps per PPO iteration
COMMON = ["--no-progress", "--print-every", "0", "--checkpoint-every", "2", "--eval-every", "3"]


def _start(run: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.Popen(
        [sys.executable, str(RECIPES / "train.py"), "--env", ENV_ID, "--timesteps", "3000",
         "--n-envs", str(N_ENVS), "--seed", "1", "--out", str(run), *COMMON, *extra],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _resume(run: Path, timesteps: int) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(RECIPES / "train.py"), "--out", str(run), "--resume",
         "--timesteps", str(timesteps), *COMMON],
        capture_output=True, text=True, timeout=120)


def _rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _wait_rows(proc: subprocess.Popen, path: Path, n: int, timeout: float = 60.0) -> None:
    t0 = time.time()
    while len(_rows(path)) < n:
        if proc.poll() is not None:
            raise AssertionError(f"train.py ended early ({proc.returncode}): {proc.stderr.read()}")
        if time.time() - t0 > timeout:
            proc.kill()
            raise AssertionError(f"no {n} curve rows after {timeout} s")
        time.sleep(0.02)


def _temps(run: Path) -> list[Path]:
    """What an interrupted atomic write leaves: dot-names with 'tmp' (files, dirs, links)."""
    return [p for p in run.rglob(".*") if "tmp" in p.name]


def _newest_checkpoint(run: Path) -> dict:
    manifests = [json.loads(p.read_text()) for p in run.glob("checkpoints/step_*/manifest.json")]
    assert manifests, f"no complete checkpoint in {run}: {sorted(os.listdir(run))}"
    return max(manifests, key=lambda m: m["env_steps"])


def _check_resumed(run: Path, total: int) -> None:
    from stable_baselines3 import PPO

    curve = _rows(run / "curve.csv")
    steps = [int(r["env_steps"]) for r in curve]
    assert steps == sorted(set(steps)), f"curve.csv env_steps not strictly increasing: {steps}"
    assert steps[-1] == total
    # one row per PPO iteration, the iteration counter matches the env steps of the model
    assert [int(r["iteration"]) for r in curve] == [s // ROLLOUT for s in steps]
    assert steps == [ROLLOUT * (k + 1) for k in range(len(steps))], steps
    evals = [int(r["env_steps"]) for r in _rows(run / "eval_curve.csv")]
    assert evals == sorted(set(evals)), f"eval_curve.csv env_steps: {evals}"
    assert evals[0] == 0 and evals[-1] == total
    model = PPO.load(run / "model.zip", device="cpu")  # plain SB3 loads the latest
    assert model.num_timesteps == total
    ckpt = _newest_checkpoint(run)
    assert ckpt["env_steps"] == total and ckpt["iteration"] == total // ROLLOUT
    best = PPO.load(run / "best" / "model.zip", device="cpu")
    assert best.num_timesteps <= total
    assert (run / "best" / "vecnormalize.pkl").is_file()
    assert not _temps(run), _temps(run)
    config = json.loads((run / "config.json").read_text())
    assert config["num_timesteps"] == total
    assert config["sessions"][-1]["status"] == "finished"


def test_sigterm_saves_then_resume_continues(tmp_path):
    rng = random.Random(2401)
    run = tmp_path / "run"
    proc = _start(run)
    _wait_rows(proc, run / "curve.csv", rng.randint(3, 7))
    time.sleep(rng.uniform(0.0, 0.4))
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, (proc.returncode, err[-2000:])
    config = json.loads((run / "config.json").read_text())
    assert config["sessions"][-1]["status"] == "interrupted"
    assert config["sessions"][-1]["signal"] == "SIGTERM"
    ckpt = _newest_checkpoint(run)
    # the final save is at the end of the last complete iteration, as the curve's last row
    curve = _rows(run / "curve.csv")
    assert ckpt["env_steps"] == int(curve[-1]["env_steps"]) == config["num_timesteps"]
    assert ckpt["iteration"] == int(curve[-1]["iteration"]) == ckpt["env_steps"] // ROLLOUT
    assert not _temps(run), _temps(run)
    total = ckpt["env_steps"] + 3 * ROLLOUT
    done = _resume(run, total)
    assert done.returncode == 0, done.stderr[-3000:]
    _check_resumed(run, total)
    statuses = [s["status"] for s in json.loads((run / "config.json").read_text())["sessions"]]
    assert statuses == ["interrupted", "finished"]


def test_sigkill_then_resume_truncates_and_cleans(tmp_path):
    rng = random.Random(2402)
    run = tmp_path / "run"
    proc = _start(run)
    _wait_rows(proc, run / "curve.csv", rng.randint(4, 8))
    # kill while a checkpoint is being written when the poll catches one, else soon after
    deadline = time.time() + rng.uniform(0.3, 1.5)
    while time.time() < deadline and not _temps(run):
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    seen = max(int(r["env_steps"]) for r in _rows(run / "curve.csv"))
    # what a kill at another moment leaves: a half-written temporary file and folder
    (run / ".config.json.k1ll3d.json.tmp").write_text("{")
    (run / "checkpoints").mkdir(exist_ok=True)
    partial = run / "checkpoints" / ".step_999936.k1ll3d.tmp"
    partial.mkdir()
    (partial / "model.zip").write_bytes(b"PK\x03\x04 half")
    total = seen + 4 * ROLLOUT
    done = _resume(run, total)
    assert done.returncode == 0, done.stderr[-3000:]
    _check_resumed(run, total)
    sessions = json.loads((run / "config.json").read_text())["sessions"]
    assert [s["status"] for s in sessions] == ["killed", "finished"]
    assert sessions[1]["resumed_from"] <= seen


@pytest.mark.parametrize("leftover", ["manifest", "model"])
def test_resume_skips_an_incomplete_newest_checkpoint(tmp_path, leftover):
    """A checkpoint folder whose manifest is missing, or whose files do not match it, is not
    a checkpoint: --resume takes the newest complete one (in-process, no training)."""
    sys.path.insert(0, str(RECIPES))
    import checkpoint

    run = tmp_path / "run"
    good = run / "checkpoints" / "step_128"
    good.mkdir(parents=True)
    (good / "model.zip").write_bytes(b"model")
    (good / "vecnormalize.pkl").write_bytes(b"stats")
    checkpoint.write_manifest(good, {"env_steps": 128, "iteration": 2})
    bad = run / "checkpoints" / "step_192"
    bad.mkdir()
    (bad / "model.zip").write_bytes(b"model 2")
    (bad / "vecnormalize.pkl").write_bytes(b"stats 2")
    if leftover == "model":
        checkpoint.write_manifest(bad, {"env_steps": 192, "iteration": 3})
        (bad / "model.zip").write_bytes(b"mod")  # truncated after the manifest was written
    found = checkpoint.latest_checkpoint(run)
    assert found is not None and found.path == good and found.env_steps == 128


def test_resume_of_a_run_killed_before_its_first_checkpoint(tmp_path, capsys):
    """A run killed while it was still building its env has a config.json but no checkpoint:
    --resume starts it again from step 0 (in-process, 2 PPO iterations)."""
    sys.path.insert(0, str(RECIPES))
    import train

    from v2p_envs.io import write_json

    run = tmp_path / "run"
    config = train.resolve_config(train.parse_args(
        ["--env", ENV_ID, "--n-envs", str(N_ENVS), "--timesteps", "3000"]))
    config["sessions"] = [{"command": ["train.py"], "status": "running"}]
    write_json(run / "config.json", config)
    (run / "curve.csv").write_text("env_steps,iteration\n64,1\n12")  # a stale row, a torn one
    (run / ".model.zip.k1ll3d.zip.tmp").write_bytes(b"PK")
    assert train.main(["--out", str(run), "--resume", "--timesteps", str(2 * ROLLOUT),
                       "--no-progress", "--print-every", "0", "--eval-every", "0"]) == 0
    capsys.readouterr()
    steps = [int(r["env_steps"]) for r in _rows(run / "curve.csv")]
    assert steps == [ROLLOUT, 2 * ROLLOUT]
    assert _newest_checkpoint(run)["env_steps"] == 2 * ROLLOUT
    assert not _temps(run)
    sessions = json.loads((run / "config.json").read_text())["sessions"]
    assert [s["status"] for s in sessions] == ["killed", "finished"]


def test_truncate_csv_keeps_complete_increasing_rows(tmp_path):
    sys.path.insert(0, str(RECIPES))
    import checkpoint

    path = tmp_path / "curve.csv"
    path.write_text("env_steps,x\n64,a\n128,b\n128,dup\n192,c\n2")  # a duplicate, a torn line
    assert checkpoint.truncate_csv(path, 128, "env_steps") == 3
    assert path.read_text() == "env_steps,x\n64,a\n128,b\n"
    assert checkpoint.truncate_csv(path, 128, "env_steps") == 0  # idempotent


def test_lr_schedule_state_survives_a_resume():
    """The KL of the last update (SB3's logger forgets it in a new process) and the warm-up
    factor come back from the checkpoint: the first update after a resume gets the rate the
    uninterrupted run would have used."""
    from types import SimpleNamespace

    sys.path.insert(0, str(RECIPES))
    import sb3_extras

    def model(lr, kl):
        values = {} if kl is None else {"train/approx_kl": kl}
        return SimpleNamespace(learning_rate=lr, lr_schedule=None, num_timesteps=640, n_steps=32,
                               n_envs=2, logger=SimpleNamespace(name_to_value=values))

    kwargs = {"schedule": "warmup", "learning_rate": 5e-4, "warmup_steps": 6400}
    before = sb3_extras.LearningRateCallback(**kwargs)
    before.model = model(1e-4, kl=0.1)
    before.warmup_scale = 0.5
    state = before.state_dict()
    assert state == {"warmup_scale": 0.5, "last_kl": 0.1}
    before._on_rollout_end()
    after = sb3_extras.LearningRateCallback(**kwargs)
    after.load_state_dict(state)
    after.model = model(1e-4, kl=None)  # a new process: no KL logged yet
    after._on_training_start()
    after._on_rollout_end()
    assert after.warmup_scale == before.warmup_scale
    assert after.model.learning_rate == pytest.approx(before.model.learning_rate)
