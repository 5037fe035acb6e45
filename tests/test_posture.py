"""The ready-posture cache: a cached posture (this process or disk) is the search's result bit for bit, and the
key changes with what the search reads and not with what it does not (visual-only geoms and meshes)."""
from __future__ import annotations

import copy

import fino_sim.envs.posture as P  # first: importing fino_sim sets MUJOCO_GL before mujoco loads

# isort: split
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytestmark = pytest.mark.sim
AXES = ("0 0 1", "0 1 0", "0 0 1", "0 1 0", "0 0 1", "0 1 0", "0 0 1")


def arm_xml(obstacle_x: float = 0.1, visual_size: float = 0.03) -> str:
    """A 7-joint arm of capsules (each link also carries a massless visual-only sphere), a table and an obstacle."""
    body = '<site name="tip" pos="0 0 0.06"/>'
    for i in reversed(range(7)):
        body = (f'<body name="link{i}" pos="0 0 {0.1 if i else 0.05}"><joint axis="{AXES[i]}" range="-2.6 2.6"/>'
                '<geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.02"/>'
                f'<geom type="sphere" size="{visual_size}" contype="0" conaffinity="0" density="0"/>{body}</body>')
    return f"""<mujoco><compiler angle="radian"/><worldbody>
      <geom type="box" pos="0.4 0 -0.02" size="0.3 0.3 0.02"/>
      <geom type="box" pos="{obstacle_x} 0.15 0.1" size="0.05 0.05 0.1"/>{body}</worldbody></mujoco>"""


def problem(xml: str, qpos=None) -> tuple:
    """ready_posture's arguments for the tip at the pose it has in one reachable configuration."""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[:] = [0.3, 0.9, 0.0, 0.9, 0.0, 0.9, 0.0]
    mujoco.mj_kinematics(m, d)
    site = m.site("tip").id
    pos, rot = d.site_xpos[site].copy(), Rotation.from_matrix(d.site_xmat[site].reshape(3, 3))
    d.qpos[:] = 0.0 if qpos is None else qpos
    return m, d, np.arange(7), site, pos, rot, np.zeros(7), set(range(1, m.nbody))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty posture cache (memory and disk), a cheap search (4 starts) and a count of searches."""
    monkeypatch.setenv("FINO_SIM_CACHE", str(tmp_path))
    monkeypatch.setattr(P, "_MEMORY", {})
    monkeypatch.setattr(P, "RESTARTS", 2)
    searches = []
    search = P.search_posture
    monkeypatch.setattr(P, "search_posture", lambda *a, **k: searches.append(1) or search(*a, **k))
    return searches, tmp_path / "posture", search


def test_cached_posture_is_the_search_bit_for_bit(cache):
    searches, folder, search = cache
    args = problem(arm_xml())
    fresh = search(*args)
    assert np.linalg.norm(fresh - [0.3, 0.9, 0.0, 0.9, 0.0, 0.9, 0.0]) < 0.5   # it solved the pose

    first = P.ready_posture(*args)                     # searched, kept in memory and on disk
    assert len(searches) == 1 and np.array_equal(first, fresh) and first.dtype == np.float64
    (stored,) = folder.glob("*.npy")
    assert not list(folder.glob("*.tmp"))
    first[0] += 1.0                                    # the caller's copy, not the cache's
    assert np.array_equal(P.ready_posture(*args), fresh) and len(searches) == 1
    P.clear_memory_cache()
    assert np.array_equal(P.ready_posture(*args), fresh) and len(searches) == 1   # from disk
    assert np.array_equal(P.ready_posture(*args, cache=False), fresh) and len(searches) == 2

    stored.write_bytes(b"not a posture")               # an unreadable file is searched again and replaced
    P.clear_memory_cache()
    assert np.array_equal(P.ready_posture(*args), fresh) and len(searches) == 3
    assert np.array_equal(np.load(stored), fresh)


def test_the_key_follows_what_the_search_reads():
    base = problem(arm_xml())
    key = P.search_key(base[0], base[1].qpos, *base[2:], n_wrist=3)
    same = problem(arm_xml(visual_size=0.05))          # visual-only geoms differ: the search reads none of them
    assert P.search_key(same[0], same[1].qpos, *same[2:], n_wrist=3) == key
    moved = problem(arm_xml(obstacle_x=0.5))           # a collision geom moved
    other_state = problem(arm_xml(), qpos=[0.1] * 7)
    for args in (moved, other_state):
        assert P.search_key(args[0], args[1].qpos, *args[2:], n_wrist=3) != key
    m, d, idx, site, pos, rot, ref, bodies = base
    for changed in ((pos + [0.01, 0, 0], rot, ref, bodies, 3), (pos, rot * Rotation.from_rotvec([0, 0, 0.1]), ref,
                    bodies, 3), (pos, rot, ref + 0.1, bodies, 3), (pos, rot, ref, bodies - {7}, 3),
                    (pos, rot, ref, bodies, 2)):
        p, r, rf, b, n = changed
        assert P.search_key(m, d.qpos, idx, site, p, r, rf, b, n) != key


def test_baxter_posture_from_the_cache_is_the_search_on_a_visually_different_model(monkeypatch):
    """A real Baxter build: the posture the env got (searched, or from this process's or the disk cache) equals a
    fresh search on its model with the visual-only meshes shrunk, under the same key (rendered and physics-only
    builds share one entry)."""
    import gymnasium as gym

    from fino_sim.config import TASKS

    calls = []
    cached = P.ready_posture

    def record(m, d_now, *args, **kwargs):
        q = cached(m, d_now, *args, **kwargs)
        calls.append((copy.deepcopy(m), d_now.qpos.copy(), args, q))
        return q

    monkeypatch.setattr(P, "ready_posture", record)
    gym.make(TASKS["push"], robot="Baxter", render=False, audio=False).unwrapped.close()
    ((m, qpos, args, q_env),) = calls

    visual = copy.deepcopy(m)
    mesh = mujoco.mjtGeom.mjGEOM_MESH
    physics = {int(visual.geom_dataid[g]) for g in range(visual.ngeom)
               if visual.geom_type[g] == mesh and (visual.geom_contype[g] or visual.geom_conaffinity[g])}
    shrunk = [k for k in range(visual.nmesh) if k not in physics]
    for k in shrunk:
        v0, nv = visual.mesh_vertadr[k], visual.mesh_vertnum[k]
        visual.mesh_vert[v0:v0 + nv] *= 0.5
    assert len(shrunk) > 10
    d = mujoco.MjData(visual)
    d.qpos[:] = qpos
    assert P.search_key(visual, qpos, *args) == P.search_key(m, qpos, *args)
    assert np.array_equal(P.search_posture(visual, d, *args), q_env)
