"""Inverse kinematics for the arm's ready pose.

robosuite's OSC keeps the arm near its reset joint configuration through null-space torques, so
the reset configuration decides which of the arm's many postures every motion of an episode
stays close to. Driving Baxter to the ready pose from robosuite's default configuration leaves a
forearm roll and an elbow at their limits (3-6 cm tracking error, measured); this module instead
picks a collision-free posture with the wrist joints near mid-range.

The search (42 least-squares starts, about 2 CPU-seconds for Baxter) is a pure function of its inputs, so its result is
cached: in memory per process, and on disk in ``posture/`` of fino-sim's cache folder
(:func:`fino_sim.config.cache_root`), keyed by everything the search reads (see
:func:`search_key`). A cached posture is the array the search returned, bit for bit.
"""
from __future__ import annotations

import hashlib
import os
import platform
import tempfile
from importlib import metadata
from pathlib import Path

import mujoco
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from fino_sim.config import cache_root

#: Joint-limit margin (rad) kept by the solution.
MARGIN = 0.15
#: Random restarts after the two informed starts (fixed seed: the ready pose is part of the model).
RESTARTS = 40

#: Solved postures of this process, by :func:`search_key`.
_MEMORY: dict[str, np.ndarray] = {}
#: Model array prefixes that neither the kinematics nor the contacts of collision geoms read
#: (rendering, names, bounding-volume trees); geoms and meshes are hashed per collision geom.
_NOT_READ = ("geom_", "mesh_", "cam_", "light_", "tex_", "mat_", "skin_", "bvh_", "oct_", "name_", "names",
             "text_", "paths")


def arm_joint_ranges(m, qpos_idx) -> tuple[np.ndarray, np.ndarray]:
    jids = [int(np.flatnonzero(m.jnt_qposadr == i)[0]) for i in qpos_idx]
    return m.jnt_range[jids, 0].copy(), m.jnt_range[jids, 1].copy()


def collides(m, d: mujoco.MjData, robot_bodies: set) -> bool:
    """Whether any robot geom penetrates anything (itself, the table, an object)."""
    mujoco.mj_forward(m, d)
    for c in d.contact[:d.ncon]:
        if c.dist < 0 and (m.geom_bodyid[c.geom1] in robot_bodies or m.geom_bodyid[c.geom2] in robot_bodies):
            return True
    return False


def ready_posture(m, d_now, qpos_idx, site: int, pos, rot: Rotation, ref, robot_bodies,
                  n_wrist: int = 3, cache: bool = True) -> np.ndarray:
    """Joint angles putting ``site`` at ``pos``/``rot``: collision-free, the last ``n_wrist``
    joints near mid-range, the rest near ``ref``. Raises if no start converges.

    With ``cache`` the result of an earlier search with the same inputs (this process, or one stored
    on disk) is returned instead of searching again; ``cache=False`` always searches and stores nothing.
    """
    if not cache:
        return search_posture(m, d_now, qpos_idx, site, pos, rot, ref, robot_bodies, n_wrist)
    key = search_key(m, d_now.qpos, qpos_idx, site, pos, rot, ref, robot_bodies, n_wrist)
    q = _MEMORY.get(key)
    if q is None:
        q = _load(key, len(qpos_idx))
        if q is None:
            q = search_posture(m, d_now, qpos_idx, site, pos, rot, ref, robot_bodies, n_wrist)
            _store(key, q)
        _MEMORY[key] = q
    return q.copy()


def clear_memory_cache() -> None:
    """Forget the postures solved in this process (the disk cache stays)."""
    _MEMORY.clear()


def cache_dir() -> Path:
    """Folder of the stored postures: ``posture/`` in :func:`fino_sim.config.cache_root`."""
    return cache_root() / "posture"


def search_key(m, qpos, qpos_idx, site: int, pos, rot: Rotation, ref, robot_bodies, n_wrist: int = 3) -> str:
    """sha256 over every input of :func:`search_posture`: the model as the search reads it
    (:func:`model_digest`), the state ``qpos``, the arguments, ``MARGIN`` and ``RESTARTS``, the versions
    of the libraries that compute it (MuJoCo, robosuite, NumPy, SciPy), the CPU architecture and this
    module's source."""
    h = hashlib.sha256()
    h.update(model_digest(m).encode())
    for a in (np.asarray(qpos, np.float64), np.asarray(qpos_idx, np.int64), np.asarray(pos, np.float64),
              rot.as_quat(), np.asarray(ref, np.float64), np.asarray(sorted(int(b) for b in robot_bodies), np.int64),
              np.array([int(site), int(n_wrist)], np.int64)):
        h.update(repr(a.shape).encode() + a.tobytes())
    versions = [mujoco.__version__, np.__version__, _version("scipy"), _version("robosuite"), platform.machine()]
    h.update(repr((versions, MARGIN, RESTARTS)).encode())
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()


def model_digest(m) -> str:
    """sha256 of what the kinematics and the contact test read from ``m``: every model array except
    rendering, names and bounding-volume trees; of the geoms only those that can collide (contype or
    conaffinity set, or named in a contact pair), each with the vertices and faces of its mesh
    (visual-only geoms, and so the render-only decimation of their meshes, do not change the digest)."""
    h = hashlib.sha256()
    for name in sorted(dir(m)):
        value = getattr(m, name)
        if name.startswith("_") or not isinstance(value, np.ndarray) or name.startswith(_NOT_READ):
            continue
        h.update(name.encode() + repr(value.shape).encode() + np.ascontiguousarray(value).tobytes())
    for name in sorted(dir(m.opt)):
        if not name.startswith("_"):
            h.update(name.encode() + np.asarray(getattr(m.opt, name)).tobytes())
    paired = set(m.pair_geom1.tolist()) | set(m.pair_geom2.tolist())
    rows = [name for name in sorted(dir(m)) if name.startswith("geom_") and name != "geom_dataid"
            and isinstance(getattr(m, name), np.ndarray) and getattr(m, name).shape[:1] == (m.ngeom,)]
    for g in range(m.ngeom):
        if not (m.geom_contype[g] or m.geom_conaffinity[g] or g in paired):
            continue
        h.update(f"geom {g}".encode())
        for name in rows:
            h.update(np.ascontiguousarray(getattr(m, name)[g]).tobytes())
        data = int(m.geom_dataid[g])
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and data >= 0:
            v0, nv = m.mesh_vertadr[data], m.mesh_vertnum[data]
            f0, nf = m.mesh_faceadr[data], m.mesh_facenum[data]
            h.update(m.mesh_vert[v0:v0 + nv].tobytes() + m.mesh_face[f0:f0 + nf].tobytes()
                     + m.mesh_scale[data].tobytes() + m.mesh_pos[data].tobytes() + m.mesh_quat[data].tobytes())
        else:
            h.update(str(data).encode())      # hfields and SDFs: their model arrays are hashed in full above
    return h.hexdigest()


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "none"


def _load(key: str, n: int) -> np.ndarray | None:
    """The stored posture for ``key``, or None if absent or unreadable (then it is searched again)."""
    path = cache_dir() / f"{key}.npy"
    try:
        q = np.load(path, allow_pickle=False)
    except (OSError, ValueError):
        return None
    if q.dtype != np.float64 or q.shape != (n,) or not np.all(np.isfinite(q)):
        return None
    return q


def _store(key: str, q: np.ndarray) -> None:
    """Write the posture to temp then rename (a crash never leaves a partial file under the key's name);
    a read-only or full cache folder only costs the next process a search."""
    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.save(f, q, allow_pickle=False)
            os.replace(tmp, folder / f"{key}.npy")
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass


def search_posture(m, d_now, qpos_idx, site: int, pos, rot: Rotation, ref, robot_bodies,
                   n_wrist: int = 3) -> np.ndarray:
    """The uncached search behind :func:`ready_posture`: two informed starts and ``RESTARTS``
    random ones (seed 0), the lowest-cost collision-free solution within 2 mm and 1.1 deg."""
    lo, hi = arm_joint_ranges(m, qpos_idx)
    span = hi - lo
    centre = (lo + hi) / 2
    d = mujoco.MjData(m)
    d.qpos[:] = d_now.qpos
    pos = np.asarray(pos, float)
    ref = np.clip(np.asarray(ref, float), lo + MARGIN + 1e-3, hi - MARGIN - 1e-3)
    wrist = np.zeros(len(lo))
    wrist[-n_wrist:] = 1.0

    def residual(q):
        d.qpos[qpos_idx] = q
        mujoco.mj_kinematics(m, d)
        r = Rotation.from_matrix(d.site_xmat[site].reshape(3, 3))
        # 1 cm ~ 0.1 rad ~ a tenth of a joint range off mid-range
        return np.r_[(d.site_xpos[site] - pos) * 100, (rot * r.inv()).as_rotvec() * 10,
                     (q - ref) / span * 0.5, (q - centre) / span * wrist]

    rng = np.random.default_rng(0)
    starts = [ref, np.clip(d_now.qpos[qpos_idx], lo + MARGIN + 1e-3, hi - MARGIN - 1e-3)]
    starts += [rng.uniform(lo + MARGIN, hi - MARGIN) for _ in range(RESTARTS)]
    best = None
    for q0 in starts:
        sol = least_squares(residual, q0, bounds=(lo + MARGIN, hi - MARGIN))
        r = residual(sol.x)
        if np.linalg.norm(r[:3]) > 0.2 or np.linalg.norm(r[3:6]) > 0.2:  # 2 mm, 1.1 deg
            continue
        d.qpos[qpos_idx] = sol.x
        if collides(m, d, robot_bodies):
            continue
        cost = float(np.sum(r[6:] ** 2))
        if best is None or cost < best[0]:
            best = (cost, sol.x.copy())
    if best is None:
        raise RuntimeError(f"no collision-free arm posture reaches the ready pose {np.round(pos, 3).tolist()}")
    return best[1]
