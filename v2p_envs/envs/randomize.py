"""Domain randomisation of gravity, friction and object mass (the paper's DR), per reset.

Each environment copy has its own friction, masses and gravity (``mjbatch`` per-simulation
model fields); at a training reset they are set to the nominal values times factors drawn
uniformly from the ranges below (evaluation resets restore the nominal values). The ranges are
this project's choice (the paper names the parameters, not the ranges): +-5% gravity magnitude
with a tilt of up to ~3 degrees, hand and object friction +-30%, object mass +-30% (inertia
scaled with it, i.e. a density change).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np


@dataclass(frozen=True)
class Randomization:
    enabled: bool = True
    gravity_scale: tuple[float, float] = (0.95, 1.05)
    gravity_tilt_rad: float = 0.05
    friction_scale: tuple[float, float] = (0.7, 1.3)
    object_mass_scale: tuple[float, float] = (0.7, 1.3)


@dataclass(frozen=True)
class Perturbation:
    """Per-episode changes of the *robust* evaluation protocol (frame-0 starts, seeded): the
    manipulated object moved in the table plane (uniform in a disc) and turned about the
    vertical by up to ``object_yaw_rad``, hand and object friction and the object's mass drawn
    from the DR ranges (gravity nominal). A task with a static support under the object (the
    hammer's rest, the toothbrush's carton) gets ``supported_pos_m`` and no yaw, so the object
    stays on its support."""

    object_pos_m: float = 0.005
    object_yaw_rad: float = float(np.deg2rad(5.0))
    supported_pos_m: float = 0.002
    physics: Randomization = field(default_factory=lambda: Randomization(
        gravity_scale=(1.0, 1.0), gravity_tilt_rad=0.0))

    def draw(self, rng: np.random.Generator, supported: bool) -> tuple[np.ndarray, float]:
        """(dx, dy) in metres and a yaw in radians for one episode."""
        radius = self.supported_pos_m if supported else self.object_pos_m
        r, phi = radius * np.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * np.pi)
        yaw = 0.0 if supported else float(rng.uniform(-self.object_yaw_rad, self.object_yaw_rad))
        return np.array([r * np.cos(phi), r * np.sin(phi)]), yaw


def apply_randomization(target: dict[str, np.ndarray], nominal: mujoco.MjModel,
                        rand: Randomization | None, rng: np.random.Generator,
                        ids: dict[str, np.ndarray]) -> dict[str, float]:
    """Write nominal x random factors into one copy's parameter rows ``target`` (views of
    ``geom_friction``, ``body_mass``, ``body_inertia``, ``gravity``); nominal values when
    ``rand`` is None."""
    target["gravity"][:] = nominal.opt.gravity
    geoms = np.concatenate([ids["hand_geoms"], ids["object_geoms"]]).astype(int)
    target["geom_friction"][geoms] = nominal.geom_friction[geoms]
    bodies = ids["object_bodies"]
    target["body_mass"][bodies] = nominal.body_mass[bodies]
    target["body_inertia"][bodies] = nominal.body_inertia[bodies]
    if rand is None or not rand.enabled:
        return {}
    g = float(rng.uniform(*rand.gravity_scale))
    tilt = rng.uniform(-rand.gravity_tilt_rad, rand.gravity_tilt_rad, size=2)
    direction = np.array([np.sin(tilt[0]), np.sin(tilt[1]), -1.0])
    direction /= np.linalg.norm(direction)
    target["gravity"][:] = g * np.linalg.norm(nominal.opt.gravity) * direction
    f_hand = float(rng.uniform(*rand.friction_scale))
    f_obj = float(rng.uniform(*rand.friction_scale))
    target["geom_friction"][ids["hand_geoms"], 0] *= f_hand
    target["geom_friction"][ids["object_geoms"], 0] *= f_obj
    mass = float(rng.uniform(*rand.object_mass_scale))
    target["body_mass"][bodies] *= mass
    target["body_inertia"][bodies] *= mass
    return {"gravity_scale": g, "friction_hand": f_hand, "friction_object": f_obj,
            "object_mass_scale": mass}
