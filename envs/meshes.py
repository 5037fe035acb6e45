"""Asset processing for the scenes: decimated copies of the robots' visual-only meshes.

Render cost follows the triangle count, so :func:`decimate_visual_meshes` (an XML processor) is
the scene's big render-speed lever: :class:`~fino_sim.envs.scene.FinoScene` applies it when the
envs render (``mesh_fraction=0.1``: Baxter's visual meshes go from 332k to ~98k faces, Panda's
from 182k to 68k; open borders kept, so Baxter's open shells get no see-through gaps). Collision
meshes, masses and inertias are left alone, so physics is unchanged. ``python bench/bench_step.py
--skip-physics`` times both.
"""
from __future__ import annotations

import hashlib
import os
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from fino_sim.config import cache_root

#: Part of each cached OBJ file's key: raise it when the simplification's output changes, so that
#: files written by older code are not reused.
_DECIMATE_VERSION = 3


def decimate_visual_meshes(xml: str, fraction: float = 0.1, *, min_faces: int = 2000,
                           cache_dir: str | None = None, method: str = "auto") -> str:
    """Return ``xml`` with its large visual-only meshes replaced by decimated copies (OBJ files in
    ``meshes/`` of ``cache_dir``, default :func:`fino_sim.config.cache_root`).

    A mesh is decimated only if every geom using it has contype = conaffinity = 0 (no physics),
    no textured material, and it has at least ``min_faces`` faces; it is reduced to about
    ``fraction`` of its faces by :func:`simplify_mesh` (``method``) after welding coincident
    vertices (MuJoCo's OBJ loader splits vertices at normal/uv seams; simplifying unwelded copies
    opens holes).
    The model's visual geoms keep their placement: vertices are written back in the file frame,
    scale applied. Use as a robosuite XML processor: ``env.set_xml_processor(decimate_visual_meshes)``
    before the sim is (re)built, or compile the returned XML yourself.
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    method = _simplify_method(method)
    model = mujoco.MjModel.from_xml_string(xml)
    root = ET.fromstring(xml)
    elements = {el.get("name"): el for el in root.iter("mesh") if el.get("name") and el.get("file")}
    cache = os.path.join(cache_dir or cache_root(), "meshes")
    os.makedirs(cache, exist_ok=True)
    changed = False
    for mesh_id in _visual_only_meshes(model, min_faces):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, mesh_id)
        el = elements.get(name)
        if el is None or el.get("refpos") or el.get("refquat"):
            continue
        verts, faces = _mesh_in_file_frame(model, mesh_id)
        key = hashlib.sha1(verts.tobytes() + faces.tobytes()
                           + f"{fraction}:{method}:{_DECIMATE_VERSION}".encode()).hexdigest()[:16]
        path = os.path.join(cache, f"{name}_{key}.obj")
        if not os.path.exists(path):
            new_v, new_f = simplify_mesh(verts, faces, fraction, method)
            _write_obj(path, new_v, new_f)
        el.set("file", path)
        el.attrib.pop("scale", None)  # already applied to the written vertices
        changed = True
    return ET.tostring(root, encoding="unicode") if changed else xml


def _visual_only_meshes(model: mujoco.MjModel, min_faces: int) -> list[int]:
    physics, ok = set(), set()
    for g in range(model.ngeom):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        mesh = int(model.geom_dataid[g])
        mat = model.geom_matid[g]
        textured = mat >= 0 and bool((model.mat_texid[mat] >= 0).any())
        if model.geom_contype[g] or model.geom_conaffinity[g] or textured:
            physics.add(mesh)
        else:
            ok.add(mesh)
    return sorted(i for i in ok - physics if model.mesh_facenum[i] >= min_faces)


def _mesh_in_file_frame(model: mujoco.MjModel, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Compiled vertices mapped back to the (scaled) file frame: v_file = R(mesh_quat) v + mesh_pos."""
    v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    f0, nf = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, model.mesh_quat[mesh_id])
    verts = model.mesh_vert[v0:v0 + nv].astype(np.float64) @ rot.reshape(3, 3).T + model.mesh_pos[mesh_id]
    return verts, model.mesh_face[f0:f0 + nf].astype(np.int64)


def _simplify_method(method: str) -> str:
    if method not in ("auto", "quadric", "cluster"):
        raise ValueError(f"method must be 'auto', 'quadric' or 'cluster', got {method!r}")
    if method == "cluster":
        return method
    try:
        import fast_simplification  # noqa: F401
        return "quadric"
    except ImportError:
        if method == "quadric":
            raise ValueError("method='quadric' needs the fast-simplification package "
                             "(pip install fast-simplification)") from None
        return "cluster"


def simplify_mesh(verts: np.ndarray, faces: np.ndarray, fraction: float,
                  method: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Weld, then reduce to ~``fraction`` of the faces. ``quadric``: quadric edge collapse (the
    ``fast-simplification`` package), open borders kept; ``cluster``: vertex clustering, no dependency but
    cruder (at 10% it leaves flipped, dark-shaded patches on Baxter's thin shells); ``auto``:
    quadric when installed."""
    method = _simplify_method(method)
    verts, faces = weld_vertices(verts, faces)
    faces = _clean_faces(faces)
    if method == "cluster":
        return cluster_decimate(verts, faces, int(round(fraction * len(faces))))
    import fast_simplification
    # open borders kept: Baxter's shells are open meshes, and collapsing their rims opens see-through gaps
    v, f = fast_simplification.simplify(verts.astype(np.float32), faces.astype(np.int32),
                                        target_reduction=1.0 - fraction, preserve_border=True)
    return np.asarray(v, np.float64), _clean_faces(np.asarray(f, np.int64))


def weld_vertices(verts: np.ndarray, faces: np.ndarray, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (grid rounding); returns (verts, faces)."""
    keys = np.round((verts - verts.min(axis=0)) / tol).astype(np.int64)
    _, first, inverse = np.unique(_cell_ids(keys), return_index=True, return_inverse=True)
    return verts[first], inverse.reshape(-1)[faces]


def _cell_ids(keys: np.ndarray) -> np.ndarray:
    """One int64 per (non-negative) integer 3-vector: 1-D np.unique is much faster than axis=0."""
    if keys.max(initial=0) < 1 << 21:
        return (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]
    return np.unique(keys, axis=0, return_inverse=True)[1].reshape(-1)


def cluster_decimate(verts: np.ndarray, faces: np.ndarray, target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Weld, then vertex-cluster on the coarsest grid whose result keeps >= ``target_faces`` faces
    (bisection on the cell size). Degenerate and duplicate triangles are removed."""
    verts, faces = weld_vertices(verts, faces)
    faces = _clean_faces(faces)
    if len(faces) <= target_faces:
        return verts, faces
    lo, hi = 0.0, float(np.ptp(verts, axis=0).max())
    best = (verts, faces)
    for _ in range(20):
        cell = (lo + hi) / 2
        v, f = _cluster(verts, faces, cell)
        if len(f) >= target_faces:
            lo, best = cell, (v, f)
        else:
            hi = cell
    return best


def _cluster(verts: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    keys = np.floor((verts - verts.min(axis=0)) / cell).astype(np.int64)
    _, inverse = np.unique(_cell_ids(keys), return_inverse=True)
    inverse = inverse.reshape(-1)
    count = np.bincount(inverse)
    centres = np.stack([np.bincount(inverse, weights=verts[:, k]) for k in range(3)], axis=1) / count[:, None]
    return centres, _clean_faces(inverse[faces])


def _clean_faces(faces: np.ndarray) -> np.ndarray:
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[keep]
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    return faces[np.sort(first)]


def _write_obj(path: str, verts: np.ndarray, faces: np.ndarray) -> None:
    used = np.unique(faces)  # drop vertices no face uses
    remap = np.full(len(verts), -1, np.int64)
    remap[used] = np.arange(len(used))
    lines = [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in verts[used]]
    lines += [f"f {a} {b} {c}" for a, b, c in remap[faces] + 1]
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    os.replace(tmp, path)  # atomic: parallel workers never read a half-written file
