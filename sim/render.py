"""Headless offscreen rendering of the head-mounted world camera: RGB, depth, segmentation, and
the camera geometry (intrinsics, projection of world points to pixels) that gaze synthesis and
bounding boxes need.

The OpenGL context is created explicitly for the backend named by ``MUJOCO_GL`` (``egl`` when
unset: Mesa's software rasteriser on a CPU machine, the vendor driver on a GPU; ``osmesa``;
``glfw`` with a display), so rendering works whatever was imported first.  One
:class:`Renderer` per :class:`~sim.scene.Scene` (creating one costs about 0.1-0.3 s); reuse it
across resets and trials.

Pixel conventions (everywhere in this module): ``u`` is the column (to the right), ``v`` the row
(down), pixel centres at integer coordinates, so the image spans ``[-0.5, W - 0.5]``; boxes are
integer ``(x0, y0, x1, y1)`` with ``x1``, ``y1`` exclusive (``mask[y0:y1, x0:x1]``).  Depth is the
distance along the optical axis in metres.  A camera with ``sensorsize`` keeps its field of view
(99 x 53 degrees for ``world_cam``) at every render size, so a size that is not 16:9 has
non-square pixels (``fx != fy``); :func:`camera_intrinsics` accounts for it.

The image shows ``data`` as it is: in :func:`sim.trial.run_trial`'s ``on_step(k)`` that is the
kinematics computed at the start of the previous physics step (2 ms old); projection uses the same
camera pose (``data.cam_xpos``/``cam_xmat``), so pixels and projected points always agree.
"""

from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass
from typing import Callable, Dict, Optional, Sequence, Tuple, Union

import mujoco
import numpy as np

DEFAULT_WIDTH = 128
BACKENDS = ("egl", "osmesa", "glfw")

_INSTALL_HELP = (
    "Headless rendering needs an OpenGL backend: EGL (MUJOCO_GL=egl; a GPU driver such as "
    "NVIDIA's, or Mesa's software renderer: apt-get install libegl1 libgl1 libegl-mesa0), or "
    "OSMesa (MUJOCO_GL=osmesa; apt-get install libosmesa6), or with a display MUJOCO_GL=glfw. "
    "Set MUJOCO_GL before starting Python; MUJOCO_EGL_DEVICE_ID picks the GPU for EGL."
)

CameraRef = Union[int, str]


class RenderBackendError(RuntimeError):
    """No usable OpenGL backend; the message says what to install and which MUJOCO_GL to try."""


# --- OpenGL context ---------------------------------------------------------------------------

_contexts_created = 0


def contexts_created() -> int:
    """How many OpenGL contexts this process has created (renderer reuse is testable)."""
    return _contexts_created


def gl_backend(requested: Optional[str] = None) -> str:
    """The backend to use: ``requested``, else ``MUJOCO_GL``, else ``egl``; validated."""
    name = (requested if requested is not None else os.environ.get("MUJOCO_GL", "")).strip().lower()
    if name in ("", "egl"):
        return "egl"
    if name in BACKENDS:
        return name
    raise RenderBackendError(
        f"unknown OpenGL backend MUJOCO_GL={name!r}; use one of {', '.join(BACKENDS)}. {_INSTALL_HELP}"
    )


def create_gl_context(width: int, height: int, backend: Optional[str] = None):
    """A current OpenGL context of ``backend`` (see :func:`gl_backend`), or a clear error."""
    global _contexts_created
    name = gl_backend(backend)
    platform = os.environ.get("PYOPENGL_PLATFORM", "")
    if name in ("egl", "osmesa") and platform.lower() != name:
        if "OpenGL.platform" in sys.modules and platform:
            raise RenderBackendError(
                f"MUJOCO_GL={name} but PyOpenGL was already loaded with PYOPENGL_PLATFORM={platform!r}; "
                f"set PYOPENGL_PLATFORM={name} (or leave it unset) before anything imports OpenGL. "
                + _INSTALL_HELP
            )
        os.environ["PYOPENGL_PLATFORM"] = name  # read by PyOpenGL on its first import
    try:
        module = importlib.import_module(f"mujoco.{name}")
        ctx = module.GLContext(int(width), int(height))
        ctx.make_current()
    except Exception as e:  # ImportError, OSError (missing library), RuntimeError, AttributeError
        raise RenderBackendError(
            f"cannot create an OpenGL context with MUJOCO_GL={name}: {type(e).__name__}: {e}. {_INSTALL_HELP}"
        ) from e
    _contexts_created += 1
    return ctx


# --- camera geometry --------------------------------------------------------------------------


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for one render size (pixel centres at integers)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_deg(self) -> Tuple[float, float]:
        """Horizontal and vertical field of view (of a centred principal point)."""
        return (float(np.degrees(2 * np.arctan(self.width / (2 * self.fx)))),
                float(np.degrees(2 * np.arctan(self.height / (2 * self.fy)))))


def default_height(width: int) -> int:
    return max(1, int(round(width * 9 / 16)))


def _camera_id(model: mujoco.MjModel, cam: CameraRef) -> int:
    if isinstance(cam, str):
        cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
        if cid < 0:
            raise ValueError(f"no camera named {cam!r} in the model")
        return cid
    cid = int(cam)
    if not 0 <= cid < model.ncam:
        raise ValueError(f"camera id {cid} out of range [0, {model.ncam})")
    return cid


def camera_intrinsics(model: mujoco.MjModel, cam: CameraRef, width: int,
                      height: Optional[int] = None) -> Intrinsics:
    """fx, fy, cx, cy of camera ``cam`` rendered at ``width`` x ``height`` (default 16:9).

    A camera with ``sensorsize``/``focal`` keeps its field of view at any size: fx = W focal_x /
    sensor_w, fy = H focal_y / sensor_h; its ``principal`` offset (length units) shifts the
    principal point.  A ``fovy`` camera has square pixels.
    """
    cid = _camera_id(model, cam)
    w = int(width)
    h = int(height) if height is not None else default_height(w)
    if model.cam_projection[cid] != mujoco.mjtProjection.mjPROJ_PERSPECTIVE:
        raise ValueError("only perspective cameras are supported")
    sw, sh = (float(s) for s in model.cam_sensorsize[cid])
    if sw > 0 and sh > 0:
        f_x, f_y, p_x, p_y = (float(v) for v in model.cam_intrinsic[cid])
        fx, fy = w * f_x / sw, h * f_y / sh
        # a positive principal offset moves the principal point left and up (checked against
        # rendering in tests/test_render.py)
        cx = w * (0.5 - p_x / sw) - 0.5
        cy = h * (0.5 - p_y / sh) - 0.5
    else:
        fy = 0.5 * h / np.tan(np.radians(model.cam_fovy[cid]) / 2)
        fx = fy
        cx, cy = w / 2 - 0.5, h / 2 - 0.5
    return Intrinsics(float(fx), float(fy), float(cx), float(cy), w, h)


@dataclass(frozen=True)
class Projection:
    uv: np.ndarray  # (N, 2) pixel coordinates (u = column, v = row); NaN behind the camera
    depth: np.ndarray  # (N,) metres along the optical axis (negative: behind the camera)
    in_view: np.ndarray  # (N,) bool: in front of the near plane and inside the image (occlusion ignored)


def project(points_world: np.ndarray, model: mujoco.MjModel, data: mujoco.MjData, cam: CameraRef,
            width: int, height: Optional[int] = None) -> Projection:
    """Pixel coordinates, depth and in-view mask of world points for camera ``cam``'s current pose
    (``data.cam_xpos``/``cam_xmat``, i.e. as last computed by mj_forward/mj_step)."""
    cid = _camera_id(model, cam)
    k = camera_intrinsics(model, cid, width, height)
    p = np.atleast_2d(np.asarray(points_world, float))
    R = data.cam_xmat[cid].reshape(3, 3)  # columns: camera x (right), y (up), z (backwards)
    pc = (p - data.cam_xpos[cid]) @ R
    depth = -pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        front = depth > 1e-9
        u = np.where(front, k.cx + k.fx * pc[:, 0] / depth, np.nan)
        v = np.where(front, k.cy - k.fy * pc[:, 1] / depth, np.nan)
    near = model.vis.map.znear * model.stat.extent
    in_view = (depth > near) & (u >= -0.5) & (u < k.width - 0.5) & (v >= -0.5) & (v < k.height - 0.5)
    return Projection(np.column_stack([u, v]), depth, in_view)


# --- segmentation labels ----------------------------------------------------------------------


@dataclass(frozen=True)
class SegmentationLabels:
    """Geom ids -> entities: 0 background (floor, person, nothing), 1 table, 2 hand, 3.. objects."""

    names: Tuple[str, ...]
    geom_entity: np.ndarray  # (ngeom + 1,) entity of geom g at index g + 1; index 0 = no geom

    BACKGROUND = 0
    TABLE = 1
    HAND = 2

    @classmethod
    def from_scene(cls, scene) -> "SegmentationLabels":
        m = scene.model
        ent = np.zeros(m.ngeom + 1, np.int16)
        table = [g for g in range(m.ngeom) if (m.geom(g).name or "").startswith("table")]
        ent[np.asarray(table, int) + 1] = cls.TABLE
        ent[np.asarray(scene.hand_geoms, int) + 1] = cls.HAND
        names = ["background", "table", "hand"]
        for name, h in scene.objects.items():
            ent[np.asarray(h.geoms, int) + 1] = len(names)
            names.append(name)
        return cls(tuple(names), ent)

    def entities(self, seg: np.ndarray) -> np.ndarray:
        """Per-pixel entity ids of a geom-id segmentation (-1 = no geom)."""
        return self.geom_entity[np.asarray(seg) + 1]

    def id_of(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown entity {name!r}; known: {', '.join(self.names)}") from None


@dataclass(frozen=True)
class ObjectBox:
    name: str
    box: Tuple[int, int, int, int]  # x0, y0, x1, y1 (x1, y1 exclusive)
    pixels: int
    centroid: Tuple[float, float]  # (u, v) mean of the object's pixels
    mask: Optional[np.ndarray] = None  # (H, W) bool, when asked for


def object_boxes(seg: np.ndarray, labels: SegmentationLabels, names: Optional[Sequence[str]] = None,
                 min_pixels: int = 1, masks: bool = False) -> Dict[str, ObjectBox]:
    """Boxes (and optionally masks) of the visible entities ``names`` (default: the catalog
    objects) in a geom-id segmentation; entities with fewer than ``min_pixels`` are left out."""
    ent = labels.entities(seg)
    wanted = list(names) if names is not None else list(labels.names[3:])
    counts = np.bincount(ent.ravel(), minlength=len(labels.names))
    out: Dict[str, ObjectBox] = {}
    for name in wanted:
        k = labels.id_of(name)
        if counts[k] < max(1, min_pixels):
            continue
        mask = ent == k
        vv, uu = np.nonzero(mask)
        out[name] = ObjectBox(name, (int(uu.min()), int(vv.min()), int(uu.max()) + 1, int(vv.max()) + 1),
                              int(counts[k]), (float(uu.mean()), float(vv.mean())), mask if masks else None)
    return out


# --- renderer ---------------------------------------------------------------------------------


@dataclass
class Frame:
    rgb: Optional[np.ndarray] = None  # (H, W, 3) uint8
    depth: Optional[np.ndarray] = None  # (H, W) float32, metres along the optical axis
    segmentation: Optional[np.ndarray] = None  # (H, W) int32 geom id, -1 where no geom


class Renderer:
    """Offscreen renderer of one camera of a scene (anything with ``model`` and ``data``; a
    :class:`~sim.scene.Scene` also gets entity labels).  Create once per scene and reuse.

    ``shadows`` and ``reflections`` are off by default (on a software rasteriser each
    shadow-casting light costs about 20 ms a frame); the scene's lights cast no shadows unless
    ``model.light_castshadow`` is set.  Sites and other debug decorations are hidden.
    """

    def __init__(self, scene, width: int = DEFAULT_WIDTH, height: Optional[int] = None,
                 camera: CameraRef = "world_cam", shadows: bool = False, reflections: bool = False,
                 backend: Optional[str] = None):
        self.scene = scene
        self.model: mujoco.MjModel = scene.model
        self.data: mujoco.MjData = scene.data
        self.camera_id = _camera_id(self.model, camera)
        self.labels = SegmentationLabels.from_scene(scene) if hasattr(scene, "objects") else None
        self._con = None
        self._gl = None
        self.width, self.height = self._check_size(width, height)
        m = self.model
        buf_w = max(self.width, int(m.vis.global_.offwidth))
        buf_h = max(self.height, int(m.vis.global_.offheight))
        self._gl = create_gl_context(buf_w, buf_h, backend)
        shadowsize = int(m.vis.quality.shadowsize)
        if shadows and shadowsize == 0:
            m.vis.quality.shadowsize = 2048  # read when the context is made; restored below
        try:
            self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        finally:
            m.vis.quality.shadowsize = shadowsize
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        if self._con.offWidth < buf_w or self._con.offHeight < buf_h:
            mujoco.mjr_resizeOffscreen(buf_w, buf_h, self._con)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scn = mujoco.MjvScene(m, maxgeom=m.ngeom + 100)
        flags = self._scn.flags
        R = mujoco.mjtRndFlag
        flags[R.mjRND_SHADOW] = bool(shadows)
        flags[R.mjRND_REFLECTION] = bool(reflections)
        flags[R.mjRND_SKYBOX] = False
        flags[R.mjRND_HAZE] = False
        flags[R.mjRND_FOG] = False
        self._opt = mujoco.MjvOption()
        self._opt.sitegroup[:] = 0
        self._opt.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = False
        self._opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = False
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self.camera_id
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)

    # --- size and geometry
    def _check_size(self, width: int, height: Optional[int]) -> Tuple[int, int]:
        w = int(width)
        h = int(height) if height is not None else default_height(w)
        if w < 1 or h < 1 or w > 4096 or h > 4096:
            raise ValueError(f"render size must be 1..4096 px per side, got {w} x {h}")
        return w, h

    def resize(self, width: int, height: Optional[int] = None) -> None:
        """Change the image size (no new context; the framebuffer grows when needed)."""
        self.width, self.height = self._check_size(width, height)
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        if self.width > self._con.offWidth or self.height > self._con.offHeight:
            self._gl.make_current()
            mujoco.mjr_resizeOffscreen(max(self.width, self._con.offWidth),
                                       max(self.height, self._con.offHeight), self._con)

    @property
    def intrinsics(self) -> Intrinsics:
        return camera_intrinsics(self.model, self.camera_id, self.width, self.height)

    def project(self, points_world: np.ndarray) -> Projection:
        return project(points_world, self.model, self.data, self.camera_id, self.width, self.height)

    # --- rendering
    def render(self, rgb: bool = True, depth: bool = False, segmentation: bool = False,
               decorate: Optional[Callable[[mujoco.MjvScene, mujoco.MjModel, mujoco.MjData], None]] = None) -> Frame:
        """Render the current state once (RGB and depth share a pass; segmentation is another).
        ``decorate(scene, model, data)`` may change the abstract scene before it is drawn (add
        geoms, change the lights): what the camera sees, never the model or the physics."""
        if self._con is None:
            raise RuntimeError("renderer is closed")
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, self.data, self._opt, None, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scn)
        if decorate is not None:
            decorate(self._scn, self.model, self.data)
        h, w = self.height, self.width
        frame = Frame()
        if rgb or depth:
            mujoco.mjr_render(self._rect, self._scn, self._con)
            c = np.empty((h, w, 3), np.uint8) if rgb else None
            z = np.empty((h, w), np.float32) if depth else None
            mujoco.mjr_readPixels(c, z, self._rect, self._con)
            if rgb:
                frame.rgb = np.ascontiguousarray(c[::-1])
            if depth:
                frame.depth = np.ascontiguousarray(self._linear_depth(z)[::-1])
        if segmentation:
            frame.segmentation = self._segmentation()
        return frame

    def rgb(self) -> np.ndarray:
        return self.render(rgb=True).rgb

    def depth(self) -> np.ndarray:
        return self.render(rgb=False, depth=True).depth

    def segmentation(self) -> np.ndarray:
        """(H, W) int32 geom ids, -1 where no geom; see :attr:`labels` for entities."""
        return self.render(rgb=False, segmentation=True).segmentation

    def _segmentation(self) -> np.ndarray:
        R = mujoco.mjtRndFlag
        flags = self._scn.flags
        flags[R.mjRND_SEGMENT] = flags[R.mjRND_IDCOLOR] = True
        try:
            mujoco.mjr_render(self._rect, self._scn, self._con)
            c = np.empty((self.height, self.width, 3), np.uint8)
            mujoco.mjr_readPixels(c, None, self._rect, self._con)
        finally:
            flags[R.mjRND_SEGMENT] = flags[R.mjRND_IDCOLOR] = False
        c = c[::-1].astype(np.int32)
        segid = c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)  # scene geom index + 1, 0 = none
        n = self._scn.ngeom
        table = np.full(n + 1, -1, np.int32)
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for i, g in enumerate(self._scn.geoms[:n]):
            if g.objtype == geom_type and g.segid >= 0:
                table[g.segid + 1] = g.objid
        return table[np.clip(segid, 0, n)]

    def _linear_depth(self, z: np.ndarray) -> np.ndarray:
        """Reversed-Z depth buffer (mjDEPTH_ZEROFAR) -> metres along the optical axis."""
        extent = self.model.stat.extent
        near = np.float32(self.model.vis.map.znear * extent)
        far = np.float32(self.model.vis.map.zfar * extent)
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        return (d / (z.astype(np.float64) + c)).astype(np.float32)

    # --- lifetime
    def close(self) -> None:
        if self._con is not None:
            try:
                self._gl.make_current()
                self._con.free()
            finally:
                self._con = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
