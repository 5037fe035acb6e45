"""RGB-D head camera: one MuJoCo render pass gives RGB uint8 and metric z-depth in mm (uint16).

Works on any raw ``mujoco.MjModel`` / ``mujoco.MjData`` (inside robosuite:
``env.sim.model._model`` and ``env.sim.data._data``).

Geometry. The camera follows a pinhole model with OpenCV-style :class:`Intrinsics` of a *full*
sensor frame (default: the Asus Xtion's 640x480 at ~58 deg x 45 deg). ``crop=(left, top, right,
bottom)`` selects a window of that full frame in pixels, and the camera renders exactly that window
at ``height x width`` through an off-centre frustum (``mjvGLCamera.frustum_*``, overwritten after
``mjv_updateScene``), so ``crop=CROP_BOX`` at 224x224 equals the full frame sliced
``[160:384, 220:444]`` for a sixth of the pixels. ``model.cam_fovy`` is ignored.

Depth. z-depth (along the optical axis) in millimetres, 0 = no reading: nothing hit, or outside
the sensor range (default 0.5-3.5 m; the Xtion PRO spec says 0.8-3.5 m, PrimeSense devices return
readings from ~0.5 m, and FAILURE's arm-occlusion filter relies on near pixels reading 0).
:class:`DepthNoise` adds a structured-light model on top when ``noise=True`` and an rng is given.

Visibility. Only geoms of the enabled groups are drawn and hit by :func:`ray_zdepth`: default
group 1 only (robosuite's visual geoms; its collision geoms are group 0). Sites are never drawn
(an opaque site would block the depth image). Semi-transparent geoms (0 < alpha < 1) are drawn
in RGB but MuJoCo does not write them to the depth buffer, while ``mj_ray`` does hit them: keep
geoms that must show in depth opaque (alpha 0 geoms are skipped by both).

Speed. ``make_fast`` (applied by the camera) turns MSAA and shadow maps off; cost follows the
triangle count, so decimating the robots' visual meshes (:func:`fino_sim.envs.meshes.decimate_visual_meshes`,
applied by the scene) is the other big lever. ``python bench/bench_step.py --skip-physics`` times both.

Lifetime. One EGL/OSMesa GL context per camera. Keep one camera per env across resets
(robosuite ``hard_reset=False`` keeps the same model and data objects); after a hard reset call
:meth:`RGBDCamera.rebind` with the new model/data, which reuses the GL context. ``close()`` frees it.
"""
from __future__ import annotations

import atexit
import functools
import math
import weakref
from dataclasses import dataclass

import mujoco
import numpy as np

#: robosuite's visual geoms are group 1, collision geoms group 0 (robosuite.models.objects.objects).
VISUAL_GEOMGROUP = (0, 1, 0, 0, 0, 0)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the full sensor frame, OpenCV convention (pixel centres at integers)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        if self.width < 1 or self.height < 1:
            raise ValueError(f"Intrinsics width/height must be >= 1, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"Intrinsics fx, fy must be > 0, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Square pixels, centred principal point, horizontal field of view ``hfov_deg``."""
        if not 0 < hfov_deg < 180:
            raise ValueError(f"hfov_deg must be in (0, 180), got {hfov_deg}")
        f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
        return cls(width, height, f, f, (width - 1) / 2, (height - 1) / 2)

    @property
    def fov_deg(self) -> tuple[float, float]:
        """(horizontal, vertical) field of view in degrees."""
        return (2 * math.degrees(math.atan(self.width / 2 / self.fx)),
                2 * math.degrees(math.atan(self.height / 2 / self.fy)))


#: Asus Xtion / PrimeSense 640x480 depth: OpenNI's default focal length 570.3422 px, which gives
#: 58.6 x 45.6 deg, matching Asus's 58 x 45 deg spec.
XTION = Intrinsics(640, 480, 570.3422, 570.3422, 319.5, 239.5)


@dataclass
class DepthNoise:
    """Structured-light (Kinect v1 / Xtion) depth noise; all randomness from the rng given to ``apply``.

    - Disparity d = f*b/z (f in full-frame pixels) gets Gaussian noise and is quantized to
      ``disparity_step_px``, so the depth step is dz = z^2 * step / (f*b): 2.9 mm at 1 m, 11.5 mm
      at 2 m for f=580, b=75 mm, step 1/8 px (Khoshelham & Elberink 2012, Sensors 12:1437;
      1/8 px sub-pixel disparity: Konolige & Mihelich, "Technical description of Kinect
      calibration", ROS wiki). sigma 0.07 px gives ~2.3 mm at 1.2 m, close to Nguyen et al.
      2012's axial sigma 1.2 + 1.9 (z - 0.4)^2 mm.
    - Projector shadow: with the projector ``baseline_m`` to the camera's right (+x), surface a near
      object hides from the projector reads 0 (a band left of near objects, as in Kinect frames).
    - Edge dropout: pixels next to a disparity jump > ``edge_jump_px`` are dropped with
      ``edge_drop_prob`` (ragged edges), plus uniform random dropout ``dropout_prob``.
    """

    baseline_m: float = 0.075
    disparity_step_px: float = 1 / 8
    disparity_sigma_px: float = 0.07
    shadow: bool = True
    edge_jump_px: float = 1.0
    edge_width_px: int = 1
    edge_drop_prob: float = 0.5
    dropout_prob: float = 0.002

    def __post_init__(self):
        if not self.baseline_m > 0:
            raise ValueError(f"DepthNoise.baseline_m must be > 0, got {self.baseline_m}")
        if self.disparity_step_px < 0 or self.disparity_sigma_px < 0:
            raise ValueError("DepthNoise.disparity_step_px and disparity_sigma_px must be >= 0, got "
                             f"{self.disparity_step_px}, {self.disparity_sigma_px}")
        if not self.edge_jump_px > 0 or self.edge_width_px < 0:
            raise ValueError(f"DepthNoise.edge_jump_px must be > 0 and edge_width_px >= 0, got "
                             f"{self.edge_jump_px}, {self.edge_width_px}")
        for name in ("edge_drop_prob", "dropout_prob"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"DepthNoise.{name} must be in [0, 1], got {getattr(self, name)}")

    def apply(self, z_m: np.ndarray, f_native: float, f_image: float,
              rng: np.random.Generator) -> np.ndarray:
        """Noisy copy of z-depth ``z_m`` (metres, 0 = no reading), float32.

        ``f_native``: focal length in sensor pixels (disparity units); ``f_image``: focal length in
        pixels of this image (the projector-shadow width is measured in image pixels).
        """
        z = np.asarray(z_m, dtype=np.float32)
        valid = z > 0
        fb = np.float32(self.baseline_m * f_native)
        disp = np.divide(fb, z, out=np.zeros_like(z), where=valid)
        # Same random fields every call, in a fixed order: same seed => same noise. 16-bit draws
        # are 5x cheaper than standard_normal here: Gaussian by inverse-CDF lookup (tails cut at
        # 4.3 sigma), and one uniform field for both dropouts: u < dropout_prob (anywhere),
        # u >= 1 - edge_drop_prob (edge pixels).
        bits = rng.integers(0, 1 << 16, (2,) + z.shape, dtype=np.uint16)
        gauss = np.take(_normal_lut(), bits[0])
        u = bits[1] * np.float32(1 / 65536)

        missing = ~valid
        missing |= u < self.dropout_prob
        if self.edge_drop_prob > 0:
            edge = _edge_mask(disp, self.edge_jump_px, self.edge_width_px)
            missing |= edge & (u >= 1 - self.edge_drop_prob)
        if self.shadow:
            missing |= _projector_shadow(disp * np.float32(f_image / f_native), valid)

        d = gauss
        d *= np.float32(self.disparity_sigma_px)
        d += disp
        if self.disparity_step_px > 0:
            step = np.float32(self.disparity_step_px)
            d /= step
            np.rint(d, out=d)
            d *= step
        missing |= d <= 0
        out = np.zeros_like(z)
        np.divide(fb, d, out=out, where=~missing)
        return out


def _edge_mask(disp: np.ndarray, jump_px: float, width: int) -> np.ndarray:
    """Pixels within ``width`` of a disparity jump (invalid pixels have disparity 0)."""
    edge = np.zeros(disp.shape, bool)
    if width <= 0:
        return edge
    jump_x = np.abs(np.diff(disp, axis=1)) > jump_px
    jump_y = np.abs(np.diff(disp, axis=0)) > jump_px
    edge[:, 1:] |= jump_x
    edge[:, :-1] |= jump_x
    edge[1:, :] |= jump_y
    edge[:-1, :] |= jump_y
    for _ in range(width - 1):
        grown = edge.copy()
        grown[:, 1:] |= edge[:, :-1]
        grown[:, :-1] |= edge[:, 1:]
        grown[1:, :] |= edge[:-1, :]
        grown[:-1, :] |= edge[1:, :]
        edge = grown
    return edge


def _projector_shadow(disp_img: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Pixels the projector (to the camera's +x) cannot light.

    Projector column u = x - d(x). Pixel x is hidden when some pixel x' > x on its row has
    u(x') <= u(x) and a larger disparity, i.e. g(x') >= g(x) with g = d - x: a suffix maximum,
    computed by log2(W) doubling steps (np.maximum.accumulate along rows is much slower).
    """
    w = disp_img.shape[1]
    # Columns on axis 0 (transposed) so every doubling step works on contiguous memory.
    g = np.where(valid.T, disp_img.T - np.arange(w, dtype=np.float32)[:, None], np.float32(-np.inf))
    # A shadow is at most as wide as the image's disparity range: bound the doubling steps.
    if not valid.any():
        return np.zeros_like(valid)
    lo = disp_img.min(initial=np.inf, where=valid)
    reach = int(np.ceil(disp_img.max(initial=0, where=valid) - lo)) + 1
    run = np.empty_like(g)  # run[x] = max of g over x < x' <= x + span
    run[:-1] = g[1:]
    run[-1] = -np.inf
    span = 1
    while span < min(reach, w - 1):
        np.maximum(run[:-span], run[span:], out=run[:-span])
        span *= 2
    return valid & (run > g + np.float32(1e-3)).T


@functools.lru_cache(maxsize=1)
def _normal_lut() -> np.ndarray:
    from scipy.special import ndtri
    return ndtri((np.arange(1 << 16) + 0.5) / (1 << 16)).astype(np.float32)


def _camera_id(model: mujoco.MjModel, camera: str | int) -> int:
    if isinstance(camera, (int, np.integer)):
        cid = int(camera)
    else:
        cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if not 0 <= cid < model.ncam:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
        raise ValueError(f"camera {camera!r} not found in the model; cameras: {names}")
    return cid


def _window(crop, intrinsics: Intrinsics) -> tuple[int, int, int, int]:
    """Full-frame pixel window (left, top, right, bottom), right/bottom exclusive."""
    if crop is None:
        return (0, 0, intrinsics.width, intrinsics.height)
    if len(crop) != 4:
        raise ValueError(f"crop must be (left, top, right, bottom), got {crop!r}")
    left, top, right, bottom = (int(v) for v in crop)
    if not (0 <= left < right <= intrinsics.width and 0 <= top < bottom <= intrinsics.height):
        raise ValueError(f"crop {crop!r} must satisfy 0 <= left < right <= {intrinsics.width} and "
                         f"0 <= top < bottom <= {intrinsics.height}")
    return (left, top, right, bottom)


def _window_tangents(window, intrinsics: Intrinsics) -> tuple[float, float, float, float]:
    """(x_left, x_right, y_bottom, y_top) of the window at unit distance, camera frame (y up)."""
    left, top, right, bottom = window
    k = intrinsics
    return ((left - 0.5 - k.cx) / k.fx, (right - 0.5 - k.cx) / k.fx,
            (k.cy - (bottom - 0.5)) / k.fy, (k.cy - (top - 0.5)) / k.fy)


def pixel_rays(pixels, height: int, width: int, *, crop=None,
               intrinsics: Intrinsics = XTION) -> np.ndarray:
    """Camera-frame ray directions (x right, y up, z = -1) through ``pixels`` = (N, 2) [row, col]
    centres of a ``height x width`` image of the window ``crop`` (None = full frame)."""
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    xl, xr, yb, yt = _window_tangents(_window(crop, intrinsics), intrinsics)
    x = xl + (px[:, 1] + 0.5) / width * (xr - xl)
    y = yt - (px[:, 0] + 0.5) / height * (yt - yb)
    return np.stack([x, y, -np.ones_like(x)], axis=1)


def ray_zdepth(model: mujoco.MjModel, data: mujoco.MjData, camera: str | int, pixels,
               height: int, width: int, *, crop=None, intrinsics: Intrinsics = XTION,
               geomgroup=VISUAL_GEOMGROUP) -> np.ndarray:
    """z-depth in mm (float, NaN = no hit) by ``mujoco.mj_ray`` from the camera through pixel centres.

    Uses the camera pose from ``mj_camlight`` (body poses as of the last mj_forward/step) and the
    same geom groups as the render.
    """
    cid = _camera_id(model, camera)
    mujoco.mj_camlight(model, data)  # as the render does
    dirs_cam = pixel_rays(pixels, height, width, crop=crop, intrinsics=intrinsics)
    rot = data.cam_xmat[cid].reshape(3, 3)
    pnt = data.cam_xpos[cid].astype(np.float64).copy()
    group = np.asarray(geomgroup, dtype=np.uint8)
    geomid = np.zeros(1, dtype=np.int32)
    out = np.full(len(dirs_cam), np.nan)
    for i, dc in enumerate(dirs_cam):
        norm = np.linalg.norm(dc)
        dist = mujoco.mj_ray(model, data, pnt, rot @ (dc / norm), group, 1, -1, geomid)
        if dist >= 0:
            out[i] = dist / norm * 1000.0  # z component of the unit ray is 1/norm
    return out


class RGBDCamera:
    """RGB uint8 (H, W, 3) and z-depth uint16 mm (H, W) from one render of a named model camera."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, camera: str | int,
                 height: int, width: int, *, crop=None, noise: bool = True,
                 intrinsics: Intrinsics = XTION, depth_noise: DepthNoise | None = None,
                 depth_range_m: tuple[float, float] | None = (0.5, 3.5),
                 geomgroup=VISUAL_GEOMGROUP, fast: bool = True, max_geom: int | None = None,
                 shadows: bool = False):
        if int(height) < 1 or int(width) < 1:
            raise ValueError(f"camera height/width must be >= 1, got {height}x{width}")
        if depth_range_m is not None and not 0 <= depth_range_m[0] < depth_range_m[1]:
            raise ValueError(f"depth_range_m must be (near, far) with 0 <= near < far, got {depth_range_m}")
        if len(geomgroup) != mujoco.mjNGROUP:
            raise ValueError(f"geomgroup must have {mujoco.mjNGROUP} entries, got {geomgroup!r}")
        self.height, self.width = int(height), int(width)
        self.intrinsics = intrinsics
        self.crop = crop
        self.window = _window(crop, intrinsics)
        self.noise = bool(noise)
        self.depth_noise = depth_noise if depth_noise is not None else DepthNoise()
        self.depth_range_m = depth_range_m
        self.geomgroup = tuple(int(bool(g)) for g in geomgroup)
        self.fast = fast
        self.camera = camera
        self._max_geom = max_geom
        #: with ``shadows`` the context gets a shadow map (:data:`SHADOW_MAP_SIZE`) and :meth:`set_shadows`
        #: switches shadows per episode; without, shadows cannot be drawn (``make_fast``)
        self.shadows = bool(shadows)
        self._tangents0 = self._tangents = _window_tangents(self.window, intrinsics)
        # Focal length in pixels of the rendered image (window scaled to width).
        self.f_image0 = self.f_image = intrinsics.fx * self.width / (self.window[2] - self.window[0])
        self.fov_scale = 1.0

        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = self.geomgroup
        self._opt.sitegroup[:] = 0
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)
        self._depth = np.empty((self.height, self.width), np.float32)
        self._gl = mujoco.GLContext(max(self.width, 640), max(self.height, 480))
        self._gl.make_current()
        _track(self)
        self._con = None
        self._bind(model, data)

    # -- context management -------------------------------------------------------------------
    def _bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._cid = _camera_id(model, self.camera)
        if self.fast:
            make_fast(model)
        if self.shadows:
            model.vis.quality.shadowsize = SHADOW_MAP_SIZE
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        self._gl.make_current()
        if self._con is not None:
            self._con.free()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        max_geom = self._max_geom or (model.ngeom + 1000)
        self._scn = mujoco.MjvScene(model, maxgeom=max_geom)
        if self.fast:
            for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE"):
                self._scn.flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self._cid
        self.model, self.data = model, data

    def set_shadows(self, on: bool) -> None:
        """Shadows on or off for the next renders (the lights that cast them are the model's
        ``light_castshadow``); only a camera built with ``shadows=True`` has a shadow map."""
        if on and not self.shadows:
            raise ValueError("this camera was built without a shadow map (shadows=False)")
        self._scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(bool(on))

    def set_fov_scale(self, k: float) -> None:
        """Scale the field of view: the window's tangents times ``k`` (k > 1 sees more), the image's focal
        length divided by it; the depth noise's disparity keeps the sensor's own focal length. 1.0 is the
        camera as built."""
        if not 0 < k < 10:
            raise ValueError(f"fov scale must be in (0, 10), got {k!r}")
        self.fov_scale = float(k)
        self._tangents = self._tangents0 if k == 1.0 else tuple(t * k for t in self._tangents0)
        self.f_image = self.f_image0 if k == 1.0 else self.f_image0 / k

    def rebind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Point the camera at another model/data (e.g. after a robosuite hard reset), reusing the
        GL context. Same model object: only the data is swapped (cheap); a new model re-uploads
        meshes and textures."""
        if self._gl is None:
            raise RuntimeError("RGBDCamera.rebind called after close()")
        if model is self.model:
            self._cid = _camera_id(model, self.camera)
            self.data = data
        else:
            self._bind(model, data)

    def close(self) -> None:
        """Free the MuJoCo render context and the GL context (idempotent)."""
        if getattr(self, "_con", None) is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
        if getattr(self, "_gl", None) is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass

    # -- rendering ----------------------------------------------------------------------------
    def render(self, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One render pass: (rgb uint8 HxWx3, depth uint16 HxW mm, 0 = no reading).

        Depth noise is applied when the camera was built with ``noise=True`` and ``rng`` is given.
        """
        rgb, z = self.render_metric()
        if self.noise and rng is not None:
            z = self.depth_noise.apply(z, self.intrinsics.fx, self.f_image, rng)
        return rgb, self.to_uint16_mm(z)

    def render_metric(self) -> tuple[np.ndarray, np.ndarray]:
        """One render pass: (rgb uint8, clean z-depth in metres float32, 0 = nothing drawn);
        no noise, no sensor range."""
        if self._con is None:
            raise RuntimeError("RGBDCamera.render called after close()")
        self._gl.make_current()
        # Camera poses from the current body poses and model.cam_pos/quat (a jitter applied since
        # the last mj_forward shows at once); touches only derived camera/light fields.
        mujoco.mj_camlight(self.model, self.data)
        mujoco.mjv_updateScene(self.model, self.data, self._opt, None, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scn)
        near, far = self._set_frustum()
        mujoco.mjr_render(self._rect, self._scn, self._con)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._con)
        rgb = np.ascontiguousarray(self._rgb[::-1])  # GL rows come bottom-up
        d = self._depth[::-1]
        # Reversed-Z buffer read with mjDEPTH_ZEROFAR: d = 1 at near, 0 at far;
        # z = n f / (n + d (f - n)). float32 is exact to ~1e-7 relative here.
        z = d * np.float32(far - near)
        z += np.float32(near)
        np.divide(np.float32(near * far), z, out=z)
        z[d <= 1e-7] = 0.0
        return rgb, z

    def _set_frustum(self) -> tuple[float, float]:
        xl, xr, yb, yt = self._tangents
        near = float(self._scn.camera[0].frustum_near)
        far = float(self._scn.camera[0].frustum_far)
        for glcam in self._scn.camera:
            glcam.orthographic = 0
            glcam.frustum_center = near * (xl + xr) / 2
            glcam.frustum_width = near * (xr - xl) / 2
            glcam.frustum_bottom = near * yb
            glcam.frustum_top = near * yt
        # The GL frustum is stored in float32; convert depth with the same values.
        return float(np.float32(near)), float(np.float32(far))

    def to_uint16_mm(self, z_m: np.ndarray) -> np.ndarray:
        """Metres -> uint16 mm with the sensor range applied (0 outside it)."""
        near, far = self.depth_range_m if self.depth_range_m is not None else (0.0, 65.535)
        mm = np.rint(z_m * np.float32(1000))
        mm[~((z_m > 0) & (z_m >= near) & (z_m <= far) & (mm <= 65535))] = 0
        return mm.astype(np.uint16)

    def ray_zdepth(self, pixels) -> np.ndarray:
        """:func:`ray_zdepth` with this camera's model, data, window, size and geom groups."""
        return ray_zdepth(self.model, self.data, self._cid, pixels, self.height, self.width,
                          crop=self.crop, intrinsics=self.intrinsics, geomgroup=self.geomgroup)


_LIVE: "weakref.WeakSet[RGBDCamera]" = weakref.WeakSet()
_ATEXIT_REGISTERED = False


def _track(camera: RGBDCamera) -> None:
    # Registered after the first GL context exists, so it runs before MuJoCo's eglTerminate
    # (atexit is last-in first-out): cameras left open are closed cleanly at exit.
    global _ATEXIT_REGISTERED
    _LIVE.add(camera)
    if not _ATEXIT_REGISTERED:
        atexit.register(lambda: [cam.close() for cam in list(_LIVE)])
        _ATEXIT_REGISTERED = True


#: Shadow map side (texels) of a camera built with ``shadows=True``: at 224x224 a 1024 map draws the
#: table's shadows without visible aliasing; each shadow-casting light adds one depth pass of this size.
SHADOW_MAP_SIZE = 1024


def make_fast(model: mujoco.MjModel) -> mujoco.MjModel:
    """Model-level cheap render settings; apply before a render context is made (RGBDCamera does,
    with ``fast=True``). MSAA off, no shadow map, no shadow-casting lights; offscreen buffer at
    least 640x480. Scene flags (shadow, reflection, skybox, fog, haze) are set per camera."""
    model.vis.quality.offsamples = 0
    model.vis.quality.shadowsize = 0
    model.light_castshadow[:] = 0
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, 640)
    model.vis.global_.offheight = max(model.vis.global_.offheight, 480)
    return model


# -- per-episode camera jitter ---------------------------------------------------------------------
_NOMINAL: dict[tuple[int, int], dict[str, np.ndarray]] = {}


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def jitter_camera(model: mujoco.MjModel, camera: str | int, rng: np.random.Generator,
                  pos_sigma_m: float = 0.01, rot_sigma_deg: float = 1.0) -> dict:
    """Move a model camera by a small random offset from its nominal pose (stored on the first
    call): position N(0, pos_sigma_m) per axis in the parent frame, orientation by a rotation
    vector N(0, rot_sigma_deg) per axis in the camera frame. Jitters never accumulate.
    RGBDCamera.render picks the new pose up at once (it runs mj_camlight). Returns the applied
    offsets (JSON-ready lists): ``camera`` (id), ``pos_offset_m``, ``rot_offset_deg`` (rotation
    vector), ``pos``, ``quat``."""
    if pos_sigma_m < 0 or rot_sigma_deg < 0:
        raise ValueError(f"pos_sigma_m and rot_sigma_deg must be >= 0, got {pos_sigma_m}, {rot_sigma_deg}")
    cid = _camera_id(model, camera)
    nominal = _nominal_pose(model, cid)
    dpos = rng.normal(0.0, pos_sigma_m, 3)
    rotvec_deg = rng.normal(0.0, rot_sigma_deg, 3)
    dquat = np.empty(4)
    angle = np.linalg.norm(rotvec_deg)
    axis = rotvec_deg / angle if angle > 0 else np.array([1.0, 0.0, 0.0])
    mujoco.mju_axisAngle2Quat(dquat, axis, math.radians(angle))
    model.cam_pos[cid] = nominal["pos"] + dpos
    model.cam_quat[cid] = _quat_mul(nominal["quat"], dquat)
    nominal["applied_pos"] = model.cam_pos[cid].copy()
    nominal["applied_quat"] = model.cam_quat[cid].copy()
    # Plain floats, so the dict can go into episode metadata (JSON) as is.
    return {"camera": cid, "pos_offset_m": dpos.tolist(), "rot_offset_deg": rotvec_deg.tolist(),
            "pos": model.cam_pos[cid].tolist(), "quat": model.cam_quat[cid].tolist()}


def restore_camera(model: mujoco.MjModel, camera: str | int) -> None:
    """Put a jittered camera back at its nominal pose (no-op if never jittered)."""
    cid = _camera_id(model, camera)
    key = (model._address, cid)
    if key in _NOMINAL:
        model.cam_pos[cid] = _NOMINAL[key]["pos"]
        model.cam_quat[cid] = _NOMINAL[key]["quat"]
        del _NOMINAL[key]


def _nominal_pose(model: mujoco.MjModel, cid: int) -> dict[str, np.ndarray]:
    key = (model._address, cid)
    entry = _NOMINAL.get(key)
    # A stale entry (model freed and its address reused, or the pose edited since) is replaced.
    if entry is None or not (np.array_equal(model.cam_pos[cid], entry["applied_pos"])
                             and np.array_equal(model.cam_quat[cid], entry["applied_quat"])):
        entry = {"pos": model.cam_pos[cid].copy(), "quat": model.cam_quat[cid].copy()}
        entry["applied_pos"], entry["applied_quat"] = entry["pos"], entry["quat"]
        _NOMINAL[key] = entry
    return entry


# -- RGB sensor effects ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class RGBEffects:
    """Per-episode colour and noise of the RGB sensor, applied to each rendered uint8 frame in this order:
    exposure (``2**exposure_ev``) and white balance (red and blue gains ``wb_r``, ``wb_b``) on linear
    intensity, then shot noise (Gaussian with variance ``shot * I``, I in [0, 1]: photon noise of a sensor
    whose full well ``1/shot`` electrons is reached at 255), read noise (std ``read`` in 8-bit levels), and
    a Gaussian blur of std ``blur_px`` image pixels (defocus); rounded back to uint8. Randomness from the
    rng given to :meth:`apply` (one field of normals per frame)."""

    exposure_ev: float = 0.0
    wb_r: float = 1.0
    wb_b: float = 1.0
    shot: float = 0.0
    read: float = 0.0
    blur_px: float = 0.0

    @property
    def identity(self) -> bool:
        return (self.exposure_ev == 0.0 and self.wb_r == 1.0 and self.wb_b == 1.0 and self.shot == 0.0
                and self.read == 0.0 and self.blur_px == 0.0)

    def apply(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.identity:
            return rgb
        x = rgb.astype(np.float32) * np.float32(1 / 255)
        gain = np.float32(2.0 ** self.exposure_ev) * np.array([self.wb_r, 1.0, self.wb_b], np.float32)
        x *= gain
        np.clip(x, 0.0, 1.0, out=x)
        if self.shot > 0 or self.read > 0:
            sigma = np.sqrt(np.float32(self.shot) * x + np.float32((self.read / 255) ** 2))
            x += sigma * rng.standard_normal(x.shape, dtype=np.float32)
        if self.blur_px > 0:
            from scipy.ndimage import gaussian_filter

            x = gaussian_filter(x, sigma=(self.blur_px, self.blur_px, 0), mode="nearest")
        return (np.clip(x, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)
