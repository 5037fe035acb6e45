"""RGB-D camera: shapes, depth vs mj_ray, direct crop vs sliced full frame, noise, sites, jitter."""
import json

import fino_sim  # noqa: F401  (selects EGL before MuJoCo loads)

# isort: split
import mujoco
import numpy as np
import pytest

from fino_sim.config import CROP_BOX
from fino_sim.envs.meshes import decimate_visual_meshes
from fino_sim.sensors.camera import (
    VISUAL_GEOMGROUP,
    XTION,
    DepthNoise,
    Intrinsics,
    RGBDCamera,
    jitter_camera,
    make_fast,
    pixel_rays,
    ray_zdepth,
    restore_camera,
)


def scene_xml(site: bool = True, collision: bool = True) -> str:
    """Table + boxes, visual geoms in group 1 (as robosuite), a big group-0 collision box above the
    table and a long site cylinder (robosuite's grip-site cylinder) through the tall box."""
    col = '<geom name="table_col" type="box" pos="0 0 0.9" size="0.5 0.4 0.2" rgba="1 0 0 1" group="0"/>'
    # Opaque here (robosuite's is alpha 0.3): transparent sites never write depth, opaque ones would.
    grip = '<site name="grip" type="cylinder" size="0.01 10" rgba="0 1 0 1" group="1"/>'
    return f"""
<mujoco>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="3 3 0.1" rgba=".5 .5 .5 1" group="1"/>
    <geom name="table" type="box" pos="0 0 0.75" size="0.5 0.4 0.05" rgba="1 1 1 1" group="1"/>
    {col if collision else ''}
    <body name="cube1" pos="0.05 0.02 0.825"><freejoint/>
      <geom type="box" size="0.025 0.025 0.025" rgba="1 0 0 1" group="1"/></body>
    <body name="cube2" pos="-0.1 0.1 0.85" euler="0 0 30"><freejoint/>
      <geom type="box" size="0.05 0.03 0.05" rgba="0 1 0 1" group="1"/></body>
    <body name="tall" pos="0.15 -0.1 0.95"><freejoint/>
      <geom type="box" size="0.04 0.08 0.15" rgba="0 0 1 1" group="1"/>
      {grip if site else ''}</body>
    <camera name="head" pos="-0.9 0 1.8" xyaxes="0 -1 0 0.6 0 0.8"/>
  </worldbody>
</mujoco>"""


def make_scene(**kw):
    model = mujoco.MjModel.from_xml_string(scene_xml(**kw))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


@pytest.fixture(scope="module")
def scene():
    return make_scene()


@pytest.fixture(scope="module")
def full(scene):
    cam = RGBDCamera(*scene, "head", 480, 640, noise=False)
    yield cam
    cam.close()


@pytest.fixture(scope="module")
def crop(scene):
    cam = RGBDCamera(*scene, "head", 224, 224, crop=CROP_BOX, noise=False)
    yield cam
    cam.close()


@pytest.mark.sim
def test_shapes_and_dtypes(full, crop):
    for cam, shape in ((full, (480, 640)), (crop, (224, 224))):
        rgb, depth = cam.render()
        assert rgb.shape == shape + (3,) and rgb.dtype == np.uint8
        assert depth.shape == shape and depth.dtype == np.uint16
        valid = depth[depth > 0]
        assert valid.size > 0.5 * depth.size
        assert 500 <= valid.min() and valid.max() <= 3500  # sensor range
        assert rgb.std() > 10  # not a blank image


def test_xtion_intrinsics():
    h, v = XTION.fov_deg
    assert abs(h - 58) < 1 and abs(v - 45) < 1
    k = Intrinsics.from_fov(640, 480, 58.0)
    assert abs(k.fov_deg[0] - 58.0) < 1e-9 and k.cx == 319.5


@pytest.mark.parametrize("which", ["full", "crop", "crop64"])
@pytest.mark.sim
def test_depth_matches_mj_ray(which, scene, full, crop):
    cam = {"full": full, "crop": crop}.get(which)
    owned = cam is None
    if owned:
        cam = RGBDCamera(*scene, "head", 64, 64, crop=CROP_BOX, noise=False)
    try:
        rng = np.random.default_rng(3)
        px = np.stack([rng.integers(0, cam.height, 400), rng.integers(0, cam.width, 400)], axis=1)
        _, depth = cam.render()
        rendered = depth[px[:, 0], px[:, 1]].astype(float)
        ray = cam.ray_zdepth(px)
        both = (rendered > 0) & np.isfinite(ray)
        assert both.sum() > 200
        err = np.abs(rendered[both] - ray[both])
        assert err.mean() < 5.0, err.mean()
        # Disagreements only at object silhouettes (a pixel centre vs a rasterised edge).
        assert np.median(err) < 1.0
        # The module-level helper agrees with the method.
        again = ray_zdepth(cam.model, cam.data, "head", px, cam.height, cam.width, crop=cam.crop)
        np.testing.assert_array_equal(again, ray)
    finally:
        if owned:
            cam.close()


@pytest.mark.sim
def test_crop_render_equals_full_frame_slice(full, crop):
    rgb_f, depth_f = full.render()
    rgb_c, depth_c = crop.render()
    left, top, right, bottom = CROP_BOX
    rgb_s, depth_s = rgb_f[top:bottom, left:right], depth_f[top:bottom, left:right]
    assert np.abs(rgb_s.astype(int) - rgb_c).mean() < 1.0
    both = (depth_s > 0) & (depth_c > 0)
    assert both.mean() > 0.8
    assert np.abs(depth_s[both].astype(int) - depth_c[both]).mean() < 2.0
    # A window one pixel off is measurably different: the test can tell.
    shifted = rgb_f[top:bottom, left + 3:right + 3]
    assert np.abs(shifted.astype(int) - rgb_c).mean() > 1.0


def test_pixel_rays_window_edges():
    # Crop pixel (0, 0) is full-frame pixel (160, 220): the same ray.
    a = pixel_rays([[0, 0]], 224, 224, crop=CROP_BOX)
    b = pixel_rays([[160, 220]], 480, 640)
    np.testing.assert_allclose(a, b)
    centre = pixel_rays([[239.5, 319.5]], 480, 640)
    np.testing.assert_allclose(centre, [[0, 0, -1]], atol=1e-12)


@pytest.mark.sim
def test_noise_deterministic_per_seed(scene):
    cam = RGBDCamera(*scene, "head", 224, 224, crop=CROP_BOX, noise=True)
    try:
        _, clean = cam.render()  # no rng: no noise
        _, a = cam.render(np.random.default_rng(7))
        _, b = cam.render(np.random.default_rng(7))
        _, c = cam.render(np.random.default_rng(8))
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)
        assert not np.array_equal(a, clean)
        assert (a == 0).mean() > (clean == 0).mean()  # edges, shadow, dropout
        both = (a > 0) & (clean > 0)
        assert np.abs(a[both].astype(int) - clean[both]).mean() < 10.0
    finally:
        cam.close()


@pytest.mark.sim
def test_noise_off_camera_ignores_rng(crop):
    _, a = crop.render(np.random.default_rng(1))
    _, b = crop.render()
    np.testing.assert_array_equal(a, b)


def test_quantization_step_grows_with_z_squared():
    noise = DepthNoise(disparity_sigma_px=0.0, shadow=False, edge_drop_prob=0.0, dropout_prob=0.0)
    f, fb = 570.0, 570.0 * 0.075
    z = np.linspace(0.9, 3.0, 4000).reshape(40, 100)
    out = noise.apply(z, f, f, np.random.default_rng(0))
    assert np.all(out > 0)
    levels = np.unique(out)
    np.testing.assert_allclose(fb / levels / (1 / 8), np.round(fb / levels / (1 / 8)), atol=1e-9)
    steps = np.diff(levels)
    mid = 0.5 * (levels[1:] + levels[:-1])
    expected = mid ** 2 * (1 / 8) / fb  # Khoshelham & Elberink 2012: dz = z^2 dd / (f b)
    np.testing.assert_allclose(steps, expected, rtol=0.02)
    assert 0.0025 < np.interp(1.0, mid, steps) < 0.0035


def test_projector_shadow_left_of_near_object():
    noise = DepthNoise(disparity_sigma_px=0.0, disparity_step_px=0.0, edge_drop_prob=0.0, dropout_prob=0.0)
    z = np.full((20, 200), 2.0)
    z[:, 100:140] = 1.0  # near block
    out = noise.apply(z, 570.0, 570.0, np.random.default_rng(0))
    width = 570.0 * 0.075 * (1 / 1.0 - 1 / 2.0)  # disparity difference: ~21 px
    zeros = np.where(out[10] == 0)[0]
    assert zeros.min() >= 100 - width - 1 and zeros.max() < 100
    assert len(zeros) == pytest.approx(width, abs=1.5)
    assert np.all(out[:, 140:] > 0)  # nothing hidden on the far side
    np.testing.assert_allclose(out[:, 100:140], 1.0)


def test_depth_noise_validation():
    with pytest.raises(ValueError, match="dropout_prob"):
        DepthNoise(dropout_prob=1.5)
    with pytest.raises(ValueError, match="baseline_m"):
        DepthNoise(baseline_m=0)


@pytest.mark.sim
def test_sites_and_collision_geoms_not_in_depth(crop):
    model, data = make_scene(site=False, collision=False)
    with RGBDCamera(model, data, "head", 224, 224, crop=CROP_BOX, noise=False) as plain:
        rgb_p, depth_p = plain.render()
    rgb_c, depth_c = crop.render()  # scene with the grip-site cylinder and the collision box
    np.testing.assert_array_equal(depth_c, depth_p)
    np.testing.assert_array_equal(rgb_c, rgb_p)
    # With sites drawn the cylinder does show up, so the comparison above can fail.
    crop._opt.sitegroup[:] = 1
    try:
        _, depth_s = crop.render()
    finally:
        crop._opt.sitegroup[:] = 0
    assert (depth_s != depth_c).sum() > 50


@pytest.mark.sim
def test_rebind_and_many_contexts(scene):
    model, data = scene
    _, ref = RGBDCamera(model, data, "head", 32, 32, crop=CROP_BOX, noise=False).render()
    for _ in range(15):  # many episodes in one process: contexts are freed
        cam = RGBDCamera(model, data, "head", 32, 32, crop=CROP_BOX, noise=False)
        np.testing.assert_array_equal(cam.render()[1], ref)
        cam.close()
        cam.close()  # idempotent
    with pytest.raises(RuntimeError, match="close"):
        cam.render()
    model2, data2 = make_scene()
    data2.qpos[:3] += [0.0, 0.2, 0.0]  # move cube1 (first free joint)
    mujoco.mj_forward(model2, data2)
    with RGBDCamera(model, data, "head", 32, 32, crop=CROP_BOX, noise=False) as cam:
        cam.rebind(model2, data2)
        moved = cam.render()[1]
        assert not np.array_equal(moved, ref)
        cam.rebind(model, data)
        np.testing.assert_array_equal(cam.render()[1], ref)


@pytest.mark.sim
def test_bad_inputs(scene):
    with pytest.raises(ValueError, match="cameras: \\['head'\\]"):
        RGBDCamera(*scene, "wrist", 32, 32)
    with pytest.raises(ValueError, match="crop"):
        RGBDCamera(*scene, "head", 32, 32, crop=(0, 0, 700, 100))
    with pytest.raises(ValueError, match="geomgroup"):
        RGBDCamera(*scene, "head", 32, 32, geomgroup=(1, 1))


@pytest.mark.sim
def test_make_fast():
    model, _ = make_scene()
    make_fast(model)
    assert model.vis.quality.offsamples == 0
    assert model.vis.global_.offwidth >= 640 and model.vis.global_.offheight >= 480


@pytest.mark.sim
def test_jitter_camera_restores_and_does_not_accumulate():
    model, data = make_scene()
    pos0, quat0 = model.cam_pos[0].copy(), model.cam_quat[0].copy()
    a = jitter_camera(model, "head", np.random.default_rng(5))
    json.dumps(a)  # metadata-ready
    assert np.linalg.norm(a["pos_offset_m"]) < 0.06 and np.linalg.norm(a["rot_offset_deg"]) < 6
    np.testing.assert_allclose(model.cam_pos[0], pos0 + a["pos_offset_m"])
    angle = 2 * np.degrees(np.arccos(min(1.0, abs(np.dot(model.cam_quat[0], quat0)))))
    assert angle == pytest.approx(np.linalg.norm(a["rot_offset_deg"]), abs=1e-6)
    b = jitter_camera(model, "head", np.random.default_rng(5))  # from nominal, not from a
    np.testing.assert_allclose(model.cam_pos[0], pos0 + b["pos_offset_m"])
    np.testing.assert_array_equal(a["pos"], b["pos"])
    restore_camera(model, "head")
    np.testing.assert_array_equal(model.cam_pos[0], pos0)
    np.testing.assert_array_equal(model.cam_quat[0], quat0)
    # The rendered view moves with the jitter.
    with RGBDCamera(model, data, "head", 32, 32, crop=CROP_BOX, noise=False) as cam:
        _, before = cam.render()
        jitter_camera(model, "head", np.random.default_rng(1), pos_sigma_m=0.02, rot_sigma_deg=2.0)
        _, after = cam.render()  # no mj_forward needed: the render updates camera poses
        restore_camera(model, "head")
        np.testing.assert_array_equal(cam.render()[1], before)
    assert not np.array_equal(before, after)


def _soup_sphere_obj(path, radius=0.08, nu=96, nv=64):
    """UV sphere written as a triangle soup (every face has its own vertices, like MuJoCo's OBJ
    loader output at normal/uv seams): simplifying it without welding would open holes."""
    th, ph = np.linspace(0, np.pi, nv + 1), np.linspace(0, 2 * np.pi, nu + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3) * radius
    idx = np.arange((nv + 1) * (nu + 1)).reshape(nv + 1, nu + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    f = np.concatenate([np.stack([a, c, d], -1).reshape(-1, 3), np.stack([a, d, b], -1).reshape(-1, 3)])
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    soup = v[f].reshape(-1, 3)
    with open(path, "w") as fh:
        fh.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in soup)
        fh.writelines(f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}\n" for i in range(len(f)))


def _methods():
    try:
        import fast_simplification  # noqa: F401
        return ["cluster", "quadric"]
    except ImportError:
        return ["cluster"]


@pytest.mark.parametrize("method", _methods())
@pytest.mark.sim
def test_decimated_visual_mesh_has_no_holes(tmp_path, method):
    obj = tmp_path / "ball.obj"
    _soup_sphere_obj(obj)
    xml = scene_xml(site=False, collision=False).replace("<worldbody>", f"""
  <asset><mesh name="ball_vis" file="{obj}"/><mesh name="ball_col" file="{obj}"/></asset>
  <worldbody>
    <geom name="ball" type="mesh" mesh="ball_vis" pos="0.02 -0.05 0.88" contype="0" conaffinity="0" group="1"/>
    <geom name="ball_c" type="mesh" mesh="ball_col" pos="0.5 2 0.5" group="0"/>""")
    xml2 = decimate_visual_meshes(xml, 0.1, min_faces=1000, cache_dir=str(tmp_path), method=method)
    m1, m2 = (mujoco.MjModel.from_xml_string(x) for x in (xml, xml2))
    vis, col = (mujoco.mj_name2id(m1, mujoco.mjtObj.mjOBJ_MESH, n) for n in ("ball_vis", "ball_col"))
    assert m2.mesh_facenum[vis] <= 0.15 * m1.mesh_facenum[vis]
    assert m2.mesh_facenum[col] == m1.mesh_facenum[col]  # physics meshes untouched
    np.testing.assert_allclose(m2.body_mass, m1.body_mass)
    depths = []
    for model in (m1, m2):
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        with RGBDCamera(model, data, "head", 224, 224, crop=CROP_BOX, noise=False) as cam:
            depths.append(cam.render()[1].astype(int))
    # Ball pixels (by mj_ray on the original model) on a 2-px grid, minus a 3-step silhouette band:
    # there a hole would show the table 5-15 cm behind the ball.
    data = mujoco.MjData(m1)
    mujoco.mj_forward(m1, data)
    rows, cols = np.mgrid[0:224:2, 0:224:2]
    ball_id = mujoco.mj_name2id(m1, mujoco.mjtObj.mjOBJ_GEOM, "ball")
    on_ball = np.array([_hit_geom(m1, data, p) == ball_id
                        for p in zip(rows.ravel(), cols.ravel(), strict=True)]).reshape(rows.shape)
    interior = on_ball
    for _ in range(3):
        interior = _erode(interior)
    assert on_ball.sum() > 100 and interior.sum() > 40
    diff = np.abs(depths[0] - depths[1])[rows, cols][interior]
    assert diff.max() <= 20 and diff.mean() < 5.0


def _hit_geom(model, data, pixel):
    d = pixel_rays([pixel], 224, 224, crop=CROP_BOX)[0]
    rot = data.cam_xmat[0].reshape(3, 3)
    gid = np.zeros(1, np.int32)
    mujoco.mj_ray(model, data, data.cam_xpos[0].copy(), rot @ (d / np.linalg.norm(d)),
                  np.array(VISUAL_GEOMGROUP, np.uint8), 1, -1, gid)
    return int(gid[0])


def _erode(mask):
    out = mask.copy()
    out[1:] &= mask[:-1]
    out[:-1] &= mask[1:]
    out[:, 1:] &= mask[:, :-1]
    out[:, :-1] &= mask[:, 1:]
    return out


@pytest.mark.sim
def test_envs_render_decimated_meshes_with_unchanged_physics():
    """The envs' default mesh_fraction=0.1 decimates the robot's visual-only meshes; collision
    meshes, masses and inertias stay, so the same seed gives the same physics bit for bit."""
    from fino_sim.rollout import make_env

    runs = {}
    for fraction in (1.0, 0.1):
        env = make_env("place", robot="Baxter", size=64, render=True, audio=False, mesh_fraction=fraction)
        m = env.scene.sim.model._model
        env.reset(seed=3)
        qpos = []
        for _ in range(12):
            env.step(env.expert_action())
            qpos.append(env.scene.sim.data._data.qpos.copy())
        runs[fraction] = (int(m.mesh_facenum.sum()), m.body_mass.copy(), m.body_inertia.copy(), np.array(qpos),
                          env.render().copy())
    full, dec = runs[1.0], runs[0.1]
    assert dec[0] < full[0] / 3, (dec[0], full[0])
    np.testing.assert_array_equal(dec[1], full[1])
    np.testing.assert_array_equal(dec[2], full[2])
    np.testing.assert_array_equal(dec[3], full[3])
    assert np.abs(dec[4].astype(int) - full[4]).mean() < 20  # the same picture, coarser shells
