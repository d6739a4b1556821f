"""Offscreen pictures of hands and task scenes (MuJoCo's renderer, ``MUJOCO_GL=egl`` or osmesa).

Every hand is drawn in the same world pose: the human (MANO) wrist frame is placed with the fingers
pointing up (+z) and the palm facing the camera (-y), and the robot root follows through the
hand's ``human_to_robot_wrist`` transform. So the pictures also check that transform: all five
hands must appear upright, palm towards the viewer, thumb on the viewer's right (a right hand).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Rotation of the MANO canonical frame in the world for pictures: fingers (-x) up, palm (-y)
# towards a camera at -y, thumb (+z) to +x. Columns are the MANO axes in world coordinates.
PICTURE_R_WORLD_MANO = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
PICTURE_WRIST_POS = np.array([0.0, 0.0, 0.25])


@dataclass(frozen=True)
class View:
    """A free camera around a look-at point: azimuth/elevation in degrees, distance in metres."""

    name: str
    azimuth_deg: float
    elevation_deg: float
    distance_m: float | None = None  # None: fit to the subject


HAND_VIEWS = (View("palm", 90.0, -8.0), View("three_quarter", 140.0, -25.0))


def ensure_gl_backend() -> str:
    """Pick an offscreen GL backend before mujoco creates a context (egl unless the user chose)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    return os.environ["MUJOCO_GL"]


class OffscreenRenderer:
    """A ``mujoco.Renderer`` that is closed deterministically (``with`` block or ``close``)."""

    def __init__(self, model: object, width: int = 640, height: int = 480) -> None:
        ensure_gl_backend()
        import mujoco

        self._mujoco = mujoco
        self.model = model
        self._renderer = mujoco.Renderer(model, height=height, width=width)

    def render(self, data: object, camera: str | object = -1,
               decorate: Callable[[object], None] | None = None) -> np.ndarray:
        """Render ``data`` from ``camera``; ``decorate(scene)`` may add geoms (mjv_connector)."""
        self._renderer.update_scene(data, camera=camera)
        if decorate is not None:
            decorate(self._renderer.scene)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def free_camera(lookat: np.ndarray, view: View, extent_m: float) -> object:
    import mujoco

    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.azimuth = view.azimuth_deg
    cam.elevation = view.elevation_deg
    cam.distance = view.distance_m if view.distance_m is not None else 1.5 * extent_m
    return cam


def hand_picture_qpos(hand: object, joints: np.ndarray) -> np.ndarray:
    """Full hand qpos (6 wrist + joints) for the picture pose described in the module docstring."""
    from scipy.spatial.transform import Rotation

    from .sim.floating_base import wrist_qpos_from_pose

    world_human = np.eye(4)
    world_human[:3, :3] = PICTURE_R_WORLD_MANO
    if getattr(hand, "side", "right") == "left":
        # MANO's left frame is the right one reflected in x (fingers +x): turn it 180 deg about
        # its y axis so it too stands fingers up, palm to the camera (thumb on the viewer's left).
        world_human[:3, :3] = PICTURE_R_WORLD_MANO @ np.diag([-1.0, 1.0, -1.0])
    world_human[:3, 3] = PICTURE_WRIST_POS
    world_root = world_human @ np.asarray(hand.human_to_robot_wrist)  # type: ignore[attr-defined]
    xyzw = Rotation.from_matrix(world_root[:3, :3]).as_quat()
    wrist = wrist_qpos_from_pose(world_root[:3, 3], xyzw[[3, 0, 1, 2]])
    return np.concatenate([wrist, np.asarray(joints, dtype=float)])


def render_hand(
    hand: object,
    joints: np.ndarray,
    views: Sequence[View] = HAND_VIEWS,
    size: tuple[int, int] = (480, 480),
) -> list[np.ndarray]:
    """Pictures (H, W, 3 uint8) of ``hand`` at hand-joint positions ``joints``, one per view."""
    import mujoco

    from .sim.scene import SceneConfig, build_scene

    spec, info = build_scene(hand=hand, config=SceneConfig(offscreen_size=size))
    for geom in ("table", "floor"):
        spec.delete(spec.geom(geom))  # a hand portrait reads better without furniture
    model = spec.compile()
    data = mujoco.MjData(model)
    hand_joint_ids = _hand_qpos_indices(model, hand, info.hand_prefix or "")
    data.qpos[hand_joint_ids] = hand_picture_qpos(hand, joints)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_forward(model, data)
    geom_ids = [i for i in range(model.ngeom) if model.geom_bodyid[i] != 0]
    pts = data.geom_xpos[geom_ids]
    center = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    extent = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) + 0.03
    images = []
    with OffscreenRenderer(model, width=size[0], height=size[1]) as renderer:
        for view in views:
            images.append(renderer.render(data, free_camera(center, view, extent)))
    return images


def _hand_qpos_indices(model: object, hand: object, prefix: str) -> np.ndarray:
    import mujoco

    names = [*hand.wrist_joint_names, *hand.joint_names]  # type: ignore[attr-defined]
    ids = []
    for name in names:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + name)
        if jid < 0:
            raise KeyError(f"joint {prefix + name!r} not in the compiled scene")
        ids.append(model.jnt_qposadr[jid])
    return np.asarray(ids)


def render_task(task: str, camera: str = "front", size: tuple[int, int] = (640, 480)) -> np.ndarray:
    """A picture of the task's objects at their initial layout on the table."""
    import mujoco

    from .sim.scene import SceneConfig, build_scene

    spec, _ = build_scene(task=task, config=SceneConfig(offscreen_size=size))
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with OffscreenRenderer(model, width=size[0], height=size[1]) as renderer:
        return renderer.render(data, camera)


def contact_sheet(
    images: Sequence[np.ndarray], labels: Sequence[str], cols: int, title: str = ""
) -> object:
    """Tile equally sized images into one labelled PIL image."""
    from PIL import Image, ImageDraw

    h, w = images[0].shape[:2]
    rows = int(np.ceil(len(images) / cols))
    top = 28 if title else 0
    sheet = Image.new("RGB", (cols * w, rows * (h + 20) + top), "white")
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text((8, 6), title, fill="black")
    for i, (img, label) in enumerate(zip(images, labels, strict=True)):
        x, y = (i % cols) * w, top + (i // cols) * (h + 20)
        sheet.paste(Image.fromarray(img), (x, y + 20))
        draw.text((x + 6, y + 4), label, fill="black")
    return sheet


def save_png(image: np.ndarray | object, path: Path) -> Path:
    """Write a PNG atomically (temp file + rename)."""
    from PIL import Image

    from .io import atomic_path

    pil = Image.fromarray(image) if isinstance(image, np.ndarray) else image
    with atomic_path(path) as tmp:  # a random temp name: a killed write leaves no clash
        pil.save(tmp, format="PNG")
    return Path(path)


def render_all(
    out_dir: Path,
    hands: Iterable[str],
    tasks: Iterable[str],
    progress: Callable[[Iterable], Iterable] = lambda x: x,
) -> dict[str, Path]:
    """Render every hand (open and closed, two views) and task; write PNGs and contact sheets.

    Returns the written paths keyed ``hand/<name>``, ``task/<name>``, ``sheet/hands`` and
    ``sheet/tasks``.
    """
    from .hands import load_hand

    out_dir = Path(out_dir)
    written: dict[str, Path] = {}
    hand_tiles, hand_labels = [], []
    task_tiles, task_labels = [], []
    jobs = [("hand", h) for h in hands] + [("task", t) for t in tasks]
    for kind, name in progress(jobs):
        if kind == "hand":
            hand = load_hand(name)
            tiles = []
            for pose_name, joints in (("open", hand.neutral_qpos), ("closed", hand.closed_qpos)):
                for view, img in zip(HAND_VIEWS, render_hand(hand, joints), strict=True):
                    tiles.append(img)
                    hand_labels.append(f"{hand.display_name}: {pose_name}, {view.name}")
            hand_tiles += tiles
            row = contact_sheet(tiles, hand_labels[-len(tiles) :], cols=len(tiles))
            written[f"hand/{name}"] = save_png(row, out_dir / "hands" / f"{name}.png")
        else:
            img = render_task(name)
            task_tiles.append(img)
            task_labels.append(name)
            written[f"task/{name}"] = save_png(img, out_dir / "tasks" / f"{name}.png")
    if hand_tiles:
        sheet = contact_sheet(
            hand_tiles,
            hand_labels,
            cols=2 * len(HAND_VIEWS),
            title="v2p-envs hands: open and closed poses",
        )
        written["sheet/hands"] = save_png(sheet, out_dir / "hands_contact_sheet.png")
    if task_tiles:
        sheet = contact_sheet(task_tiles, task_labels, cols=4, title="v2p-envs tasks")
        written["sheet/tasks"] = save_png(sheet, out_dir / "tasks_contact_sheet.png")
    return written
