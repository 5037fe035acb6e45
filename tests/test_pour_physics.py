"""The pour scene's contact filtering and solver settings (``envs/pour.py``'s ``PourPhysics``)."""
from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def pour():
    """fino_sim.envs.pour, imported by the tests that use it: it imports robosuite (0.7 s), which every pytest-xdist
    worker would otherwise pay while collecting this module, before its first test."""
    import fino_sim.envs.pour as module

    return module


@pytest.mark.parametrize("field, value, words", [
    ("solver", "SGD", "solver"), ("cone", "round", "cone"), ("iterations", 0, "iterations"),
    ("wall_table_every", -1, "wall_table_every"), ("tip_deg", 90.0, "tip_deg"), ("ls_tolerance", 1.0, "ls_tolerance"),
    ("impratio", 0.5, "impratio"),
])
def test_bad_settings_name_the_field(pour, field, value, words):
    with pytest.raises(ValueError, match=words):
        pour.PourPhysics(**{field: value})


def test_each_robot_has_tuned_defaults(pour):
    panda = pour.ROBOT_PHYSICS["Panda"]
    assert pour.ROBOT_PHYSICS["Baxter"] is pour.TUNED_PHYSICS
    assert panda.wall_table_every == 0 and panda.tolerance == 1e-8
    assert pour.COMPILED_PHYSICS.wall_table_every == 1 and pour.COMPILED_PHYSICS.tip_deg is None
    with pytest.raises(TypeError, match="PourPhysics"):
        pour.PourEnv(physics={"tolerance": 1e-4})


def _collide(m, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """MuJoCo's contype/conaffinity filter: may geom a[i] touch geom b[j]?"""
    ta, ca = m.geom_contype[a][:, None], m.geom_conaffinity[a][:, None]
    tb, cb = m.geom_contype[b][None, :], m.geom_conaffinity[b][None, :]
    return ((ta & cb) | (tb & ca)) != 0


@pytest.mark.sim
def test_standing_walls_skip_the_table_and_tipped_ones_meet_it(pour):
    import mujoco

    from fino_sim.rollout import make_env

    env = make_env("pour", robot="Panda", render=False, audio=False)
    env.reset(seed=0)
    assert env.physics is pour.ROBOT_PHYSICS["Panda"]
    m = env.scene.sim.model._model
    static = np.flatnonzero((m.body_weldid[m.geom_bodyid] == 0) & ((m.geom_contype | m.geom_conaffinity) > 0))
    beads = np.array([m.body_geomadr[b] for b in env.bead_ids[:3]])
    walls = env._cup_walls("dst")
    assert len(walls) >= 16 and len(static) > 0
    try:
        assert not _collide(m, walls, static).any()                # a standing cup rests on its bottom disc
        assert _collide(m, walls, beads).all()                     # beads still meet every wall
        pos = env.scene.body_pos("dst")
        tilt = np.deg2rad(pour.TUNED_PHYSICS.tip_deg + 10)
        env.scene.set_pose("dst", pos, (np.cos(tilt / 2), np.sin(tilt / 2), 0.0, 0.0))
        mujoco.mj_forward(m, env.scene.sim.data._data)
        env._update_walls()
        assert _collide(m, walls, static).all() and _collide(m, walls, beads).all()
        env.scene.set_pose("dst", pos)
        mujoco.mj_forward(m, env.scene.sim.data._data)
        env._update_walls()
        assert not _collide(m, walls, static).any()
        assert (m.geom_contype[walls] == pour.WALL_BIT).all()
        # the compiled settings give back the compiled bits and options
        env.physics = pour.COMPILED_PHYSICS
        env._apply_physics()
        assert (m.geom_contype == env._bits0[0]).all() and (m.geom_conaffinity == env._bits0[1]).all()
        assert m.opt.tolerance == pour.COMPILED_PHYSICS.tolerance
    finally:
        env.physics = pour.ROBOT_PHYSICS["Panda"]
        env._apply_physics()
        env.reset(seed=0)
    assert m.opt.tolerance == pour.ROBOT_PHYSICS["Panda"].tolerance and not _collide(m, walls, static).any()


def test_panda_pour_collision_carries_level_and_returns_above_the_target():
    """The collision's carry stays at the injected height from the lift on (lifted to the clean height
    first, it descended onto the target's rim and pressed it into the table), and the cup rises to the
    clean height before it returns; the clean plan's path is unchanged by the collision branch."""
    from envs.pour import LIP, TAB
    from fino_sim.failures import Injection
    from fino_sim.policies import pour as policy

    layout = {"tab": np.array([0.0, 0.056, 0.9]), "home": np.array([-0.1, 0.0, 1.1]), "lip_vec": LIP - TAB,
              "target": np.array([0.0, -0.1, 0.81]), "target_rim": 0.87, "grip_to_bottom": 0.09,
              "away": np.array([1.0, 0.0])}
    p = policy.sample_params(np.random.default_rng(0))
    hit = {w.stage: w for w in policy.plan(layout, p, Injection("collision", -0.04))}
    clean = {w.stage: w for w in policy.plan(layout, p, None)}
    low = layout["target_rim"] + layout["grip_to_bottom"] - 0.04
    assert hit["lift"].pos[2] == pytest.approx(low) and hit["carry"].pos[2] == pytest.approx(low)
    assert clean["lift"].pos[2] > low + 0.1
    for stage in ("raise", "return"):
        assert hit[stage].pos == pytest.approx(clean[stage].pos), stage
