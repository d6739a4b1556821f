"""The physics hook: SceneConfig's solver / cone / collision fields reach the compiled model,
and CoreConfig / ReplayConfig carry a SceneConfig into the environments and the replay."""

from __future__ import annotations

from dataclasses import replace

import mujoco

from v2p_envs.hands import load_hand
from v2p_envs.sim import SceneConfig, build_scene


def test_scene_config_sets_solver_options():
    cfg = SceneConfig(noslip_iterations=1, solver_iterations=30, solver_tolerance=1e-6,
                      ls_iterations=20, cone="pyramidal", disable=("warmstart",))
    model = build_scene("stack_blocks", load_hand("xhand"), cfg)[0].compile()
    assert model.opt.noslip_iterations == 1
    assert model.opt.iterations == 30 and model.opt.ls_iterations == 20
    assert model.opt.tolerance == 1e-6
    assert model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_WARMSTART


def test_hand_self_collision_off_excludes_every_hand_pair():
    hand = load_hand("xhand")
    on = build_scene("stack_blocks", hand)[0].compile()
    off = build_scene("stack_blocks", hand, SceneConfig(hand_self_collision=False))[0].compile()
    n = sum(off.body(b).name.startswith("hand/") for b in range(off.nbody))
    assert off.nexclude > on.nexclude
    assert off.nexclude >= n * (n - 1) // 2 - (n - 1)  # every pair but parent-child ones


def test_core_config_scene_reaches_the_env_model():
    from v2p_envs.envs.core import CoreConfig, TrackingCore
    from v2p_envs.references import load_reference
    from v2p_envs.tasks import get_task

    ref = load_reference("place_orange", "xhand")
    cfg = CoreConfig(physics_dt_s=0.004, randomization=None,
                     scene=replace(SceneConfig(), noslip_iterations=1, solver_iterations=40))
    core = TrackingCore(load_hand("xhand"), [ref], get_task("place_orange"), config=cfg)
    assert core.substeps == 8
    assert abs(core.model.opt.timestep - 1 / 240) < 1e-12
    assert core.model.opt.noslip_iterations == 1 and core.model.opt.iterations == 40
