"""Bimanual demonstrations: two single-hand demos (right, left) of one scene in one file.

A :class:`BimanualDemo` holds a right and a left block, each a complete ``HumanDemo`` (or each a
``RobotDemo``), validated by its own class as today; the pair adds what binds them: the same
kind, sides right and left, equal ``fps`` and frame count, the same objects (names and poses
are shared, stored once) and tasks that are the two hands' views of one bimanual task
(``<task>/right`` and ``<task>/left``, or both ``''``). Every single-hand stage therefore runs
unchanged on ``demo.right`` / ``demo.left``.

File (``.npz``, no pickles, written atomically): ``schema`` (:data:`BIMANUAL_HUMAN_SCHEMA` or
:data:`BIMANUAL_ROBOT_SCHEMA`), the shared ``fps``, ``object_names``, ``object_pose``, then each
block's own fields under ``right/`` and ``left/`` with the block's schema (``right/schema`` =
``v2p.human/1``). Problems raise :class:`~v2p_envs.demo.DemoValidationError` naming the field
with its block prefix (``left/wrist_pos``). Contract and rationale: docs/bimanual.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from .demo import HUMAN_SCHEMA, ROBOT_SCHEMA, DemoValidationError, HumanDemo, RobotDemo, _check_npz

BIMANUAL_HUMAN_SCHEMA = "v2p.bimanual_human/1"
BIMANUAL_ROBOT_SCHEMA = "v2p.bimanual_robot/1"
SIDES = ("right", "left")
_SHARED = ("fps", "object_names", "object_pose")  # stored once, at the top level
_KINDS: dict[str, type[HumanDemo] | type[RobotDemo]] = {
    BIMANUAL_HUMAN_SCHEMA: HumanDemo, BIMANUAL_ROBOT_SCHEMA: RobotDemo}
_BLOCK_SCHEMA = {HumanDemo: HUMAN_SCHEMA, RobotDemo: ROBOT_SCHEMA}

D = TypeVar("D", HumanDemo, RobotDemo)


def _bimanual_key(task: str, side: str) -> str:
    """The bimanual task a block's task names (``'open_jar/left'`` -> ``'open_jar'``)."""
    if task == "":
        return ""
    key, _, tail = task.rpartition("/")
    if tail != side:
        raise DemoValidationError(f"{side}/task", f"the {side} hand's view '<task>/{side}' of a "
                                  "bimanual task, or ''", repr(task))
    return key


@dataclass(frozen=True, eq=False)
class BimanualDemo(Generic[D]):
    """A right and a left demo of one scene (both ``HumanDemo`` or both ``RobotDemo``).

    ``task`` is the bimanual task key (``''`` for hand-only pairs); ``fps``, ``n_frames``,
    ``object_names`` and ``object_pose (T, n_obj, 7)`` are the blocks' (equal by validation).
    """

    right: D
    left: D

    def __post_init__(self) -> None:
        kind = type(self.right)
        if kind not in _BLOCK_SCHEMA or type(self.left) is not kind:
            raise DemoValidationError("(blocks)", "two HumanDemos or two RobotDemos",
                                      f"{type(self.right).__name__}, {type(self.left).__name__}")
        for side in SIDES:
            got = getattr(self, side).side
            if got != side:
                raise DemoValidationError(f"{side}/side", f"'{side}' (one right, one left hand)",
                                          repr(got))
        keys = [_bimanual_key(getattr(self, s).task, s) for s in SIDES]
        if keys[0] != keys[1]:
            raise DemoValidationError("left/task", f"the view of the right hand's task "
                                      f"{keys[0]!r}", repr(keys[1]))
        if keys[0]:
            from .bimanual_tasks import get_bimanual_task

            get_bimanual_task(keys[0])  # a block view resolved, so the task exists
        r, left = self.right, self.left
        if left.n_frames != r.n_frames:
            raise DemoValidationError("left/(frames)", f"{r.n_frames} frames (the right hand's)",
                                      str(left.n_frames))
        if left.fps != r.fps:
            raise DemoValidationError("left/fps", f"{r.fps} (the right hand's)", repr(left.fps))
        if left.object_names != r.object_names:
            raise DemoValidationError("left/object_names", f"{list(r.object_names)} (shared)",
                                      str(list(left.object_names)))
        if not np.array_equal(left.object_pose, r.object_pose):
            diff = float(np.abs(left.object_pose - r.object_pose).max())
            raise DemoValidationError("left/object_pose", "the right hand's (shared)",
                                      f"max difference {diff:.3g}")

    # ------------------------------------------------------------------ shared fields
    @property
    def task(self) -> str:
        return _bimanual_key(self.right.task, "right")

    @property
    def fps(self) -> float:
        return self.right.fps

    @property
    def n_frames(self) -> int:
        return self.right.n_frames

    @property
    def object_names(self) -> tuple[str, ...]:
        return self.right.object_names

    @property
    def object_pose(self) -> np.ndarray:
        return self.right.object_pose

    @property
    def schema(self) -> str:
        return BIMANUAL_HUMAN_SCHEMA if isinstance(self.right, HumanDemo) else BIMANUAL_ROBOT_SCHEMA

    def hand(self, side: str) -> D:
        """The block of ``side`` ("right" or "left")."""
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        return getattr(self, side)

    def replace(self, **changes: Any) -> BimanualDemo[D]:
        """A copy with ``right=`` / ``left=`` replaced, validated."""
        return dataclasses.replace(self, **changes)

    def with_objects(self, object_pose: np.ndarray) -> BimanualDemo[D]:
        """Both blocks with new shared ``object_pose`` (T, n_obj, 7)."""
        return BimanualDemo(self.right.replace(object_pose=object_pose),
                            self.left.replace(object_pose=object_pose))

    def content_hash(self) -> str:
        """Short sha256 over the schema and both blocks' content hashes."""
        text = f"{self.schema}:{self.right.content_hash()}:{self.left.content_hash()}"
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    # ------------------------------------------------------------------ files
    def _to_arrays(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {"schema": np.array(self.schema)}
        for side in SIDES:
            for key, value in getattr(self, side)._to_arrays().items():
                if key in _SHARED:
                    out.setdefault(key, value)
                else:
                    out[f"{side}/{key}"] = value
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write both blocks to one ``.npz`` atomically (a temp file renamed over ``path``)."""
        from .io import atomic_write

        path = Path(path)
        with atomic_write(path, "wb") as fh:
            np.savez_compressed(fh, **self._to_arrays())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> BimanualDemo:
        """Read and validate a bimanual file of either kind; problems raise
        :class:`~v2p_envs.demo.DemoValidationError` naming the file and the prefixed field."""
        path = Path(path)
        if not path.is_file():
            raise DemoValidationError("(file)", "an existing .npz file", "no such file", path=path)
        _check_npz(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                raw = {key: data[key] for key in data.files}
        except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
            raise DemoValidationError("(file)", "a readable npz archive",
                                      f"{type(exc).__name__}: {exc}", path=path) from exc
        try:
            return cls._from_arrays(raw)
        except DemoValidationError as exc:
            raise exc.at(path) from exc

    @classmethod
    def _from_arrays(cls, raw: dict[str, np.ndarray]) -> BimanualDemo:
        schema = str(raw.get("schema", "(missing)"))
        if schema not in _KINDS:
            raise DemoValidationError("schema", f"one of {list(_KINDS)}", repr(schema))
        kind = _KINDS[schema]
        blocks = []
        for side in SIDES:
            prefix = f"{side}/"
            block = {k[len(prefix):]: v for k, v in raw.items() if k.startswith(prefix)}
            if not block:
                raise DemoValidationError(f"{side}/(block)", "present in the file", "missing")
            block |= {k: raw[k] for k in _SHARED if k in raw}
            if str(block.get("schema", "(missing)")) != _BLOCK_SCHEMA[kind]:
                got = repr(str(block.get("schema", "(missing)")))
                raise DemoValidationError(f"{side}/schema", repr(_BLOCK_SCHEMA[kind]), got)
            try:
                blocks.append(kind._from_arrays(block))
            except DemoValidationError as exc:
                field = exc.field if exc.field in _SHARED else f"{side}/{exc.field}"
                raise DemoValidationError(field, exc.expected, exc.got) from exc
        return cls(*blocks)


def bimanual_from_hands(a: D, b: D) -> BimanualDemo[D]:
    """The pair of two demos given in either order (one right, one left)."""
    sides = sorted([a.side, b.side])
    if sides != ["left", "right"]:
        raise DemoValidationError("(sides)", "one right and one left hand", str(sides))
    return BimanualDemo(a, b) if a.side == "right" else BimanualDemo(b, a)


def load_bimanual(path: str | os.PathLike) -> BimanualDemo:
    """:meth:`BimanualDemo.load`."""
    return BimanualDemo.load(path)
