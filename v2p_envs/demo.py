"""Demonstration files: ``HumanDemo`` and ``RobotDemo`` (the contract: docs/data_contracts.md).

Both are frozen dataclasses validated on construction and on load, stored as versioned ``.npz``
files without pickles (``history`` and ``quality`` are JSON strings inside the archive). Saves are
atomic (:func:`v2p_envs.io.atomic_write`: a temporary file beside the target, renamed over it), so
a failed save leaves the previous file intact. :func:`load_demo` loads either kind.

Units: metres, seconds, radians; world frame z-up, table top at z = 0; quaternions wxyz.
Every validation problem raises :class:`DemoValidationError`, which names the file (when there is
one), the field and what was expected.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np

HUMAN_SCHEMA = "v2p.human/1"
ROBOT_SCHEMA = "v2p.robot/1"
SOURCES = ("synthetic-gt", "synthetic-estimate", "video", "retarget", "refined")
N_KEYPOINTS = 21
QUAT_TOL = 1e-3  # |‖q‖ - 1| allowed; float32 round trips stay far inside it

_D = TypeVar("_D", bound="_Demo")


class DemoValidationError(ValueError):
    """A demo (in memory or on disk) violates its data contract.

    Attributes ``path`` (file or None), ``field`` and ``expected`` say what was wrong.
    """

    def __init__(
        self, field: str, expected: str, got: str = "", path: str | os.PathLike | None = None
    ) -> None:
        self.path = None if path is None else str(path)
        self.field = field
        self.expected = expected
        self.got = got
        where = f"{self.path}: " if self.path else ""
        detail = f", got {got}" if got else ""
        super().__init__(f"{where}field '{field}': expected {expected}{detail}")

    def at(self, path: str | os.PathLike) -> DemoValidationError:
        """The same error, naming the file it came from."""
        return DemoValidationError(self.field, self.expected, self.got, path=path)


# --------------------------------------------------------------------------- field checks


def _array(
    name: str,
    value: Any,
    ndim_shape: tuple[int | None, ...],
    dtype: type = np.float64,
    finite: bool = True,
) -> np.ndarray:
    """Convert ``value`` to a read-only array and check its shape (None = any size)."""
    try:
        arr = np.array(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise DemoValidationError(
            name, f"a numeric array of shape {_fmt(ndim_shape)}", type(value).__name__
        ) from exc
    if arr.ndim != len(ndim_shape) or any(
        want is not None and have != want for have, want in zip(arr.shape, ndim_shape, strict=True)
    ):
        raise DemoValidationError(name, f"shape {_fmt(ndim_shape)}", str(arr.shape))
    if finite and arr.dtype.kind == "f" and not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise DemoValidationError(
            name,
            "finite values (no NaN/inf)",
            f"{arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}",
        )
    arr.setflags(write=False)
    return arr


def _fmt(shape: tuple[int | None, ...]) -> str:
    inner = ", ".join("*" if s is None else str(s) for s in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"


def _check_quat(name: str, quat: np.ndarray) -> None:
    norm = np.linalg.norm(quat, axis=-1)
    bad = np.abs(norm - 1.0) > QUAT_TOL
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise DemoValidationError(
            name,
            f"unit quaternions (wxyz, |norm-1| <= {QUAT_TOL})",
            f"norm {norm[idx]:.6f} at index {idx}",
        )


def _check_frames(name: str, arr: np.ndarray, n_frames: int) -> None:
    if arr.shape[0] != n_frames:
        raise DemoValidationError(
            name, f"{n_frames} frames (the length of the other fields)", f"{arr.shape[0]}"
        )


def _check_choice(name: str, value: str, choices: Sequence[str], allow_empty: bool = False) -> str:
    value = str(value)
    if allow_empty and value == "":
        return value
    if value not in choices:
        extra = " or '' (none)" if allow_empty else ""
        raise DemoValidationError(name, f"one of {list(choices)}{extra}", repr(value))
    return value


def _check_task(task: str) -> str:
    from .tasks import TASK_NAMES, get_task  # lazy: the registry imports object geometry

    if task == "":
        return task  # hand-only demo (detector output, imitator training motion)
    try:
        return get_task(task).name
    except ValueError as exc:
        known = f"a known task {list(TASK_NAMES)} or ''"
        raise DemoValidationError("task", known, repr(task)) from exc


def _check_hand(hand: str) -> str:
    from .hands import HAND_NAMES

    return _check_choice("hand", hand, HAND_NAMES)


def _positive(name: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise DemoValidationError(name, "a positive number", repr(value)) from exc
    if not np.isfinite(out) or out <= 0:
        raise DemoValidationError(name, "a positive finite number", repr(value))
    return out


def _json_list(name: str, value: Any) -> tuple[dict[str, Any], ...]:
    items = tuple(value)
    for item in items:
        if not isinstance(item, Mapping) or "stage" not in item:
            raise DemoValidationError(name, "a list of dicts, each with a 'stage' key", repr(item))
    try:
        json.dumps(items, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise DemoValidationError(name, "JSON-serialisable entries", str(exc)) from exc
    return tuple(dict(item) for item in items)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


# --------------------------------------------------------------------------- base class


@dataclass(frozen=True)
class _Demo:
    """Shared IO for both demo kinds; subclasses list their array fields and schema."""

    SCHEMA: ClassVar[str] = ""
    _JSON_FIELDS: ClassVar[tuple[str, ...]] = ("history",)
    _STR_FIELDS: ClassVar[tuple[str, ...]] = ()
    _OPTIONAL: ClassVar[tuple[str, ...]] = ()

    @property
    def n_frames(self) -> int:
        raise NotImplementedError

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps  # type: ignore[attr-defined]

    def with_history(self: _D, stage: str, **params: Any) -> _D:
        """Return a copy with one more ``history`` entry (what a pipeline stage did)."""
        entry = {"stage": stage, **params}
        return dataclasses.replace(self, history=(*self.history, entry))  # type: ignore[attr-defined]

    def replace(self: _D, **changes: Any) -> _D:
        """``dataclasses.replace`` with validation of the result."""
        return dataclasses.replace(self, **changes)

    def content_hash(self) -> str:
        """Short sha256 over every field: identifies the demo a RobotDemo came from."""
        digest = hashlib.sha256(self.SCHEMA.encode())
        for key, value in sorted(self._to_arrays().items()):
            digest.update(key.encode())
            digest.update(np.ascontiguousarray(value).tobytes())
        return digest.hexdigest()[:16]

    def data_hash(self) -> str:
        """Short sha256 over the data fields only (not the JSON ones: history, quality): equal
        for a regeneration that differs only in its recorded timings."""
        digest = hashlib.sha256(self.SCHEMA.encode())
        for key, value in sorted(self._to_arrays().items()):
            if key not in self._JSON_FIELDS:
                digest.update(key.encode())
                digest.update(np.ascontiguousarray(value).tobytes())
        return digest.hexdigest()[:16]

    def _to_arrays(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {"schema": np.array(self.SCHEMA)}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            if f.name in self._JSON_FIELDS:
                out[f.name] = np.array(json.dumps(value, default=_json_default))
            elif f.name in self._STR_FIELDS:
                out[f.name] = np.array(value)
            elif f.name == "object_names" or f.name == "joint_names":
                out[f.name] = np.array(list(value), dtype=np.str_).reshape(len(value))
            else:
                out[f.name] = np.asarray(value)
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write the demo to ``path`` atomically (temp file in the same folder, then rename)."""
        from .io import atomic_write

        path = Path(path)
        with atomic_write(path, "wb") as fh:
            np.savez_compressed(fh, **self._to_arrays())
        return path

    @classmethod
    def load(cls: type[_D], path: str | os.PathLike) -> _D:
        """Read and validate a demo file; any problem raises :class:`DemoValidationError`."""
        path = Path(path)
        if not path.is_file():
            raise DemoValidationError("(file)", "an existing .npz file", "no such file", path=path)
        _check_npz(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                raw = {key: data[key] for key in data.files}
        except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
            raise DemoValidationError(
                "(file)", "a readable npz archive", f"{type(exc).__name__}: {exc}", path=path
            ) from exc
        try:
            return cls._from_arrays(raw)
        except DemoValidationError as exc:
            raise exc.at(path) from exc

    @classmethod
    def _from_arrays(cls: type[_D], raw: dict[str, np.ndarray]) -> _D:
        schema = str(raw.get("schema", "(missing)"))
        if schema != cls.SCHEMA:
            raise DemoValidationError("schema", repr(cls.SCHEMA), repr(schema))
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in raw:
                if f.name in cls._OPTIONAL or f.name in cls._JSON_FIELDS:
                    continue
                raise DemoValidationError(f.name, "present in the file", "missing")
            value = raw[f.name]
            if f.name in cls._JSON_FIELDS:
                try:
                    kwargs[f.name] = json.loads(str(value))
                except json.JSONDecodeError as exc:
                    raise DemoValidationError(f.name, "a JSON string", str(exc)) from exc
            elif f.name in cls._STR_FIELDS:
                if value.ndim != 0 or value.dtype.kind != "U":
                    raise DemoValidationError(f.name, "a string", f"{value.dtype} {value.shape}")
                kwargs[f.name] = str(value)
            elif f.name in ("object_names", "joint_names"):
                kwargs[f.name] = tuple(str(v) for v in value.reshape(-1))
            else:
                kwargs[f.name] = value
        return cls(**kwargs)


def _check_npz(path: Path) -> None:
    """An npz archive is a zip file; say so plainly instead of numpy's pickle message."""
    if not zipfile.is_zipfile(path):
        with open(path, "rb") as fh:
            npy = fh.read(6) == b"\x93NUMPY"
        got = ("a .npy array file" if npy
               else "a file that is not a zip archive (or a truncated one)")
        raise DemoValidationError("(file)", "a readable npz archive (a zip file)", got, path=path)


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _validate_objects(obj: Any, n_frames: int) -> None:
    """Check object_names / object_pose (T, n_obj, 7); no objects and no poses is valid."""
    if obj.object_pose is None:
        if obj.object_names:
            raise DemoValidationError("object_pose", f"(T, {len(obj.object_names)}, 7) poses "
                                      "for the named objects", "None")
        _set(obj, "object_pose", np.zeros((n_frames, 0, 7)))
    names = tuple(str(n) for n in obj.object_names)
    _set(obj, "object_names", names)
    pose = _array("object_pose", obj.object_pose, (None, len(names), 7))
    _check_frames("object_pose", pose, n_frames)
    _check_quat("object_pose[..., 3:7]", pose[..., 3:7])
    _set(obj, "object_pose", pose)


# --------------------------------------------------------------------------- HumanDemo


@dataclass(frozen=True)
class HumanDemo(_Demo):
    """A human hand (MANO convention) manipulating objects, one entry per video frame.

    Arrays (T = number of frames), world frame, metres / radians / wxyz:
    ``wrist_pos (T,3)`` wrist joint position; ``wrist_quat (T,4)`` global hand orientation (the
    MANO canonical frame in the world); ``hand_pose (T,15,3)`` MANO axis-angle per joint (None
    when only keypoints are known); ``hand_shape (10,)`` MANO beta; ``keypoints (T,21,3)`` in the
    21-point order of docs/data_contracts.md; ``object_pose (T,n_obj,7)`` pos + quat per object;
    optional ``camera_K (3,3)``, ``camera_extrinsics (T,4,4)`` world-from-camera, ``contact (T,5)``
    per-finger flags (thumb..little). ``task`` is a task key or '' for a hand-only demo.
    """

    SCHEMA: ClassVar[str] = HUMAN_SCHEMA
    _STR_FIELDS: ClassVar[tuple[str, ...]] = ("task", "side", "source")
    _OPTIONAL: ClassVar[tuple[str, ...]] = ("hand_pose", "camera_K", "camera_extrinsics", "contact")

    task: str
    fps: float
    wrist_pos: np.ndarray
    wrist_quat: np.ndarray
    keypoints: np.ndarray
    hand_shape: np.ndarray = field(default_factory=lambda: np.zeros(10))
    hand_pose: np.ndarray | None = None
    object_names: tuple[str, ...] = ()
    object_pose: np.ndarray | None = None
    side: str = "right"
    source: str = "synthetic-gt"
    camera_K: np.ndarray | None = None
    camera_extrinsics: np.ndarray | None = None
    contact: np.ndarray | None = None
    history: tuple[dict[str, Any], ...] = ()

    def __post_init__(self) -> None:
        _set(self, "task", _check_task(self.task))
        _set(self, "fps", _positive("fps", self.fps))
        _set(self, "side", _check_choice("side", self.side, ("right", "left")))
        if not str(self.source).startswith("dataset:"):
            _check_choice("source", self.source, SOURCES + ("dataset:NAME",))
        wrist_pos = _array("wrist_pos", self.wrist_pos, (None, 3))
        n = wrist_pos.shape[0]
        if n < 1:
            raise DemoValidationError("wrist_pos", "at least one frame", "0 frames")
        _set(self, "wrist_pos", wrist_pos)
        quat = _array("wrist_quat", self.wrist_quat, (None, 4))
        _check_frames("wrist_quat", quat, n)
        _check_quat("wrist_quat", quat)
        _set(self, "wrist_quat", quat)
        kp = _array("keypoints", self.keypoints, (None, N_KEYPOINTS, 3))
        _check_frames("keypoints", kp, n)
        _set(self, "keypoints", kp)
        _set(self, "hand_shape", _array("hand_shape", self.hand_shape, (10,)))
        if self.hand_pose is not None:
            pose = _array("hand_pose", self.hand_pose, (None, 15, 3))
            _check_frames("hand_pose", pose, n)
            _set(self, "hand_pose", pose)
        _validate_objects(self, n)
        if self.camera_K is not None:
            _set(self, "camera_K", _array("camera_K", self.camera_K, (3, 3)))
        if self.camera_extrinsics is not None:
            ext = _array("camera_extrinsics", self.camera_extrinsics, (None, 4, 4))
            _check_frames("camera_extrinsics", ext, n)
            if not np.allclose(ext[:, 3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
                raise DemoValidationError(
                    "camera_extrinsics", "homogeneous 4x4 matrices (last row 0 0 0 1)"
                )
            _set(self, "camera_extrinsics", ext)
        if self.contact is not None:
            contact = _array("contact", self.contact, (None, 5), dtype=bool)
            _check_frames("contact", contact, n)
            _set(self, "contact", contact)
        _set(self, "history", _json_list("history", self.history))

    @property
    def n_frames(self) -> int:
        return int(self.wrist_pos.shape[0])

    @property
    def n_objects(self) -> int:
        return len(self.object_names)


# --------------------------------------------------------------------------- RobotDemo


@dataclass(frozen=True)
class RobotDemo(_Demo):
    """A robot-hand reference trajectory, the input of the tracking environments.

    ``qpos (T, 6 + n_joints)``: the floating wrist (x, y, z slides in metres, then x, y, z hinges
    in radians, as in :class:`v2p_envs.hands.HandModel`) followed by the hand joints named by
    ``joint_names`` in model order. ``tip_pos (T, n_tips, 3)`` fingertip sites and
    ``keypoint_pos (T, K, 3)`` level-1/level-2 keypoint sites, world frame.
    ``object_pose (T, n_obj, 7)`` pos + wxyz quat. ``source_demo`` is the ``content_hash`` of
    the HumanDemo it came from ('' if none); ``quality`` holds per-stage metrics.
    ``target_qpos`` (optional, same shape as ``qpos``): the PD targets that realise ``qpos``
    when they differ from it, e.g. fingers pressed into the object by the squeeze phase; the
    kinematic reference (rewards, reset states) stays ``qpos``.
    """

    SCHEMA: ClassVar[str] = ROBOT_SCHEMA
    _JSON_FIELDS: ClassVar[tuple[str, ...]] = ("history", "quality")
    _STR_FIELDS: ClassVar[tuple[str, ...]] = ("hand", "task", "side", "source_demo")
    _OPTIONAL: ClassVar[tuple[str, ...]] = ("target_qpos",)

    hand: str
    task: str
    fps: float
    qpos: np.ndarray
    joint_names: tuple[str, ...]
    tip_pos: np.ndarray
    keypoint_pos: np.ndarray
    object_names: tuple[str, ...] = ()
    object_pose: np.ndarray | None = None
    side: str = "right"
    source_demo: str = ""
    history: tuple[dict[str, Any], ...] = ()
    quality: dict[str, Any] = field(default_factory=dict)
    target_qpos: np.ndarray | None = None

    def __post_init__(self) -> None:
        _set(self, "hand", _check_hand(self.hand))
        _set(self, "task", _check_task(self.task))
        _set(self, "fps", _positive("fps", self.fps))
        _set(self, "side", _check_choice("side", self.side, ("right", "left")))
        names = tuple(str(n) for n in self.joint_names)
        if len(set(names)) != len(names):
            raise DemoValidationError("joint_names", "unique names", str(names))
        _set(self, "joint_names", names)
        qpos = _array("qpos", self.qpos, (None, 6 + len(names)))
        n = qpos.shape[0]
        if n < 1:
            raise DemoValidationError("qpos", "at least one frame", "0 frames")
        _set(self, "qpos", qpos)
        if self.target_qpos is not None:
            target = _array("target_qpos", self.target_qpos, (None, 6 + len(names)))
            _check_frames("target_qpos", target, n)
            _set(self, "target_qpos", target)
        tips = _array("tip_pos", self.tip_pos, (None, None, 3))
        _check_frames("tip_pos", tips, n)
        _set(self, "tip_pos", tips)
        kp = _array("keypoint_pos", self.keypoint_pos, (None, None, 3))
        _check_frames("keypoint_pos", kp, n)
        _set(self, "keypoint_pos", kp)
        _validate_objects(self, n)
        _set(self, "source_demo", str(self.source_demo))
        _set(self, "history", _json_list("history", self.history))
        if not isinstance(self.quality, Mapping):
            raise DemoValidationError("quality", "a dict of metrics", type(self.quality).__name__)
        _set(self, "quality", json.loads(json.dumps(dict(self.quality), default=_json_default)))

    @property
    def n_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def wrist_qpos(self) -> np.ndarray:
        return self.qpos[:, :6]

    @property
    def joint_qpos(self) -> np.ndarray:
        return self.qpos[:, 6:]

    @property
    def control_qpos(self) -> np.ndarray:
        """The PD targets: ``target_qpos`` if given, else ``qpos``."""
        return self.qpos if self.target_qpos is None else self.target_qpos


def load_demo(path: str | os.PathLike) -> HumanDemo | RobotDemo:
    """Load either kind of demo, dispatching on the file's ``schema`` field."""
    path = Path(path)
    try:
        if path.is_file():
            _check_npz(path)
        with np.load(path, allow_pickle=False) as data:
            schema = str(data["schema"]) if "schema" in data.files else "(missing)"
    except FileNotFoundError as exc:
        raise DemoValidationError(
            "(file)", "an existing .npz file", "no such file", path=path
        ) from exc
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise DemoValidationError(
            "(file)", "a readable npz archive", f"{type(exc).__name__}: {exc}", path=path
        ) from exc
    kinds = {HUMAN_SCHEMA: HumanDemo, ROBOT_SCHEMA: RobotDemo}
    if schema.startswith("v2p.bimanual_"):
        raise DemoValidationError("schema", f"one of {list(kinds)} (a bimanual file loads with "
                                  "v2p_envs.bimanual.load_bimanual)", repr(schema), path=path)
    if schema not in kinds:
        raise DemoValidationError("schema", f"one of {list(kinds)}", repr(schema), path=path)
    return kinds[schema].load(path)
