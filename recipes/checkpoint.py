"""Crash-consistent run folders: checkpoints as atomic units, and what ``--resume`` repairs.

A checkpoint is one folder ``RUN/checkpoints/step_<env steps>/`` holding ``model.zip``,
``vecnormalize.pkl``, ``config.json``, ``rng.pkl`` (torch / numpy / random states) and, written
last, ``manifest.json``: every file's size and SHA-256, the env steps, the PPO iteration and the
callbacks' counters (learning-rate state, early-stop state, best score, ...). It is built in a
temporary folder beside it (``.step_<n>.<random>.tmp``), fsynced and renamed into place, so a
folder named ``step_<n>`` is either complete or absent; a folder whose files do not match its
manifest is not a checkpoint. ``RUN/ckpt`` is a symbolic link to the newest one, replaced
atomically (a new link renamed over the old), and ``RUN/model.zip`` / ``RUN/vecnormalize.pkl``
are fixed links into ``ckpt/``: the pair a reader opens always comes from one checkpoint. The
best policy of the frame-0 evaluations is the same kind of unit under ``RUN/bests/`` with the
link ``RUN/best``. The last ``keep`` checkpoints are kept, and every best that one of them, or
``best``, names.

:func:`prepare_resume` (after a kill, or any stop) removes the temporary files and folders a
killed write left, takes the newest complete checkpoint, points ``ckpt`` and ``best`` back to it
and its best, and truncates ``curve.csv``, ``eval_curve.csv`` and SB3's ``logs/*/progress.csv``
to the rows at or before its env steps (TensorBoard event files are left as they are).
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from v2p_envs.io import (
    FILE_MODE,
    atomic_path,
    file_sha256,
    remove_stale_temps,
    write_json,
    write_text,
)

MANIFEST = "manifest.json"
CHECKPOINTS = "checkpoints"
LATEST = "ckpt"
BESTS = "bests"
BEST = "best"
LINKED = ("model.zip", "vecnormalize.pkl")  # RUN/<name> -> ckpt/<name>
FORMAT = 1
CURVES = (("curve.csv", "env_steps"), ("eval_curve.csv", "env_steps"))
SB3_PROGRESS = ("logs/*/progress.csv", "time/total_timesteps")
DIR_MODE = FILE_MODE | ((FILE_MODE & 0o444) >> 2)  # mkdtemp makes 0700 folders


@dataclass(frozen=True)
class Checkpoint:
    """A complete checkpoint folder and its manifest."""

    path: Path
    manifest: dict[str, Any]

    @property
    def env_steps(self) -> int:
        return int(self.manifest["env_steps"])

    @property
    def iteration(self) -> int:
        return int(self.manifest["iteration"])

    @property
    def state(self) -> dict[str, Any]:
        return dict(self.manifest.get("state", {}))


# ------------------------------------------------------------------ units
def write_manifest(folder: Path, meta: dict[str, Any]) -> Path:
    """``folder/manifest.json``: ``meta`` plus the size and hash of every other file."""
    files = {p.name: {"bytes": p.stat().st_size, "sha256": file_sha256(p)}
             for p in sorted(Path(folder).iterdir()) if p.is_file() and p.name != MANIFEST}
    return write_json(Path(folder) / MANIFEST, {"format": FORMAT, **meta, "files": files})


def read_unit(folder: Path) -> Checkpoint | None:
    """The checkpoint in ``folder`` if its manifest is readable and every file it names is
    there with the recorded size and hash; else None."""
    try:
        manifest = json.loads((Path(folder) / MANIFEST).read_text())
        for name, meta in manifest["files"].items():
            path = Path(folder) / name
            if path.stat().st_size != meta["bytes"] or file_sha256(path) != meta["sha256"]:
                return None
        int(manifest["env_steps"]), int(manifest["iteration"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return Checkpoint(Path(folder), manifest)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_unit(parent: Path, name: str, fill: Callable[[Path], None],
               meta: dict[str, Any]) -> Path:
    """Create ``parent/name`` as one unit: ``fill(tmp)`` writes the files into a temporary
    folder, the manifest goes last, then the folder is fsynced and renamed into place. An
    existing ``parent/name`` is kept if complete (a unit is never rewritten), else replaced."""
    parent.mkdir(parents=True, exist_ok=True)
    final = parent / name
    if read_unit(final) is not None:
        return final
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".tmp", dir=parent))
    try:
        os.chmod(tmp, DIR_MODE)
        fill(tmp)
        write_manifest(tmp, meta)
        for p in tmp.iterdir():
            _fsync(p)
        _fsync(tmp)
        if final.exists():  # an incomplete leftover of the same name
            trash = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".old.tmp", dir=parent))
            os.rename(final, trash / name)
            shutil.rmtree(trash)
        os.rename(tmp, final)
        _fsync(parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def point(link: Path, target: str) -> None:
    """Make ``link`` a symbolic link to ``target`` (relative to the link's folder), replacing
    what was there in one rename. A real folder at ``link`` (an older run layout) is moved
    aside to ``<link>.old``."""
    if link.is_symlink() and os.readlink(link) == target:
        return
    if link.is_dir() and not link.is_symlink():
        os.rename(link, link.with_name(f"{link.name}.old"))
    with atomic_path(link) as tmp:
        tmp.unlink()
        os.symlink(target, tmp)


def unpoint(link: Path) -> None:
    if link.is_symlink():
        link.unlink()


def link_target(link: Path) -> str | None:
    return os.readlink(link) if link.is_symlink() else None


# ------------------------------------------------------------------ run folders
def units(folder: Path) -> list[Path]:
    """The ``step_<n>`` folders in ``folder``, by n."""
    found = [p for p in folder.glob("step_*") if p.is_dir() and p.name[5:].isdigit()]
    return sorted(found, key=lambda p: int(p.name[5:]))


def latest_checkpoint(run: Path) -> Checkpoint | None:
    """The newest complete checkpoint of ``run`` (None if there is none)."""
    for folder in reversed(units(Path(run) / CHECKPOINTS)):
        found = read_unit(folder)
        if found is not None:
            return found
    return None


def publish(run: Path, ckpt: Path, keep: int) -> None:
    """Point ``ckpt`` (and the model / stats links) at ``ckpt``; drop all but the last
    ``keep`` checkpoints and the bests nothing names."""
    point(run / LATEST, f"{CHECKPOINTS}/{ckpt.name}")
    for name in LINKED:
        if (run / name).is_symlink() or not (run / name).exists():
            point(run / name, f"{LATEST}/{name}")
        elif (run / name).is_file():  # a plain file of an older layout
            os.replace(run / name, run / f"{name}.old")
            point(run / name, f"{LATEST}/{name}")
    for old in units(run / CHECKPOINTS)[:-keep] if keep > 0 else []:
        if old != ckpt:
            shutil.rmtree(old, ignore_errors=True)
    prune_bests(run)


def prune_bests(run: Path) -> None:
    """Delete the best-policy units that neither ``best`` nor a kept checkpoint names."""
    named = {link_target(run / BEST)}
    for folder in units(run / CHECKPOINTS):
        try:
            manifest = json.loads((folder / MANIFEST).read_text())
        except (OSError, ValueError):
            continue
        named.add(manifest.get("state", {}).get("best_dir"))
    for unit in units(run / BESTS):
        if f"{BESTS}/{unit.name}" not in named:
            shutil.rmtree(unit, ignore_errors=True)


def remove_stale(run: Path) -> list[Path]:
    """Remove what killed atomic writes left in ``run``, ``checkpoints/`` and ``bests/``:
    dot-named ``.tmp`` files (:func:`v2p_envs.io.remove_stale_temps`), links and folders.
    Only while no other process writes into ``run`` (``train.py`` holds ``train.lock``)."""
    removed: list[Path] = []
    for folder in (run, run / CHECKPOINTS, run / BESTS):
        removed += remove_stale_temps(folder)
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if not (p.name.startswith(".") and (p.name.endswith(".tmp") or ".tmp." in p.name)):
                continue
            if p.is_symlink():
                p.unlink()
            elif p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                continue
            removed.append(p)
    return removed


def truncate_csv(path: Path, max_steps: int, column: str) -> int:
    """Keep the complete rows of ``path`` whose ``column`` is <= ``max_steps`` and strictly
    above the previous kept row (a torn last line is dropped); rewritten atomically.
    Returns the number of rows dropped."""
    if not path.is_file():
        return 0
    text = path.read_text()
    lines = text.split("\n")
    complete, kept = lines[:-1], []  # the piece after the last newline is torn (or empty)
    if not complete:
        return 0
    header = next(csv.reader([complete[0]]))
    if column not in header:
        return 0
    k, last, dropped = header.index(column), None, 0
    for line in complete[1:]:
        row = next(csv.reader([line]), [])
        try:
            steps = int(float(row[k])) if len(row) == len(header) else None
        except ValueError:
            steps = None
        if steps is None or steps > max_steps or (last is not None and steps <= last):
            dropped += 1
            continue
        kept.append(line)
        last = steps
    dropped += bool(lines[-1])
    if dropped:
        write_text(path, "\n".join([complete[0], *kept]) + "\n")
    return dropped


def legacy_checkpoint(run: Path, rollout: int) -> Checkpoint | None:
    """The checkpoint of a run folder of the older layout (plain ``model.zip`` and
    ``vecnormalize.pkl``, no manifest), or None; :func:`prepare_resume` converts it."""
    model, stats = run / "model.zip", run / "vecnormalize.pkl"
    if model.is_symlink() or not model.is_file() or not stats.is_file():
        return None
    try:
        with zipfile.ZipFile(model) as archive:
            steps = int(json.loads(archive.read("data"))["num_timesteps"])
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return None
    return Checkpoint(run, {"env_steps": steps, "iteration": steps // max(rollout, 1),
                            "legacy": True, "state": {}})


def _adopt_legacy(run: Path, ckpt: Checkpoint) -> Checkpoint:
    def fill(folder: Path) -> None:
        for name in (*LINKED, "config.json"):
            if (run / name).is_file():
                shutil.copyfile(run / name, folder / name)

    meta = {k: v for k, v in ckpt.manifest.items() if k != "legacy"}
    path = write_unit(run / CHECKPOINTS, f"step_{ckpt.env_steps}", fill, meta)
    found = read_unit(path)
    assert found is not None
    return found


def prepare_resume(run: Path, ckpt: Checkpoint | None) -> tuple[Checkpoint | None,
                                                                 dict[str, Any]]:
    """Make ``run`` what it was when ``ckpt`` was written (see the module docstring); with
    ``ckpt=None`` (a run killed before its first checkpoint) what it was before it started.
    Returns the checkpoint to load and what was done, for the session record."""
    removed = remove_stale(run)
    if ckpt is not None and ckpt.manifest.get("legacy"):
        ckpt = _adopt_legacy(run, ckpt)
    steps = -1 if ckpt is None else ckpt.env_steps
    dropped: dict[str, int] = {}
    for name, column in CURVES:
        dropped[name] = truncate_csv(run / name, steps, column)
        if ckpt is None and (run / name).is_file():  # from step 0: a new file, a new header
            (run / name).unlink()
    pattern, column = SB3_PROGRESS
    for path in sorted(run.glob(pattern)):
        n = truncate_csv(path, steps, column)
        if n:
            dropped[str(path.relative_to(run))] = n
    best_dir = None if ckpt is None else ckpt.state.get("best_dir")
    if best_dir and read_unit(run / best_dir) is not None:
        point(run / BEST, best_dir)
    else:
        unpoint(run / BEST)
    # newer (complete) checkpoints cannot exist: ckpt is the newest complete one
    for unit in units(run / CHECKPOINTS):
        if int(unit.name[5:]) > steps:
            shutil.rmtree(unit, ignore_errors=True)
    if ckpt is not None:
        publish(run, ckpt.path, keep=len(units(run / CHECKPOINTS)))
    else:
        prune_bests(run)
    return ckpt, {"removed_temps": [str(p.relative_to(run)) for p in removed],
                  "dropped_rows": {k: v for k, v in dropped.items() if v}}


# ------------------------------------------------------------------ appendable logs
def append_csv_row(path: Path, fields: tuple[str, ...], row: dict[str, Any]) -> None:
    """One CSV row appended in a single write (the header first if the file is new); a kill
    can only tear the last line, which :func:`truncate_csv` drops."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    new = not path.is_file() or path.stat().st_size == 0
    if new:
        writer.writeheader()
    writer.writerow(row)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", newline="") as fh:
        fh.write(buf.getvalue())
        fh.flush()


def now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S")
