"""Controlled artifacts of a protocol run, one severity per factor (``scripts/sweep.py``,
``scripts/run_protocol.py --artifact NAME=LEVEL``).

The paper motivates fusion by EMG artifacts (motion, fatigue, electrode shift) and vision
artifacts (occlusion, lighting) but never measures them.  Each factor below maps one severity
(0 = off: the clean run, exactly) onto the generators' own artifact models or onto what the head
camera renders:

==================== ====== ============================================================= =========
factor               side   severity means                                                range
==================== ====== ============================================================= =========
``electrode_shift``  EMG    every electrode moved by this many cm (a random direction per   >= 0
                            subject, ``sim.emg``), from the first test session on
``fatigue``          EMG    ``sim.emg`` fatigue: 1 = median frequency -20 %, amplitude      >= 0
                            +30 % at full fatigue (building up over the session)
``motion_artifacts`` EMG    transients at movement onsets, 1 = about 150 uV                 >= 0
``emg_noise``        EMG    extra amplifier noise, uV RMS per channel (added in quadrature  >= 0
                            to the 1.5 uV floor)
``dead_channel``     EMG    one channel (per subject) loses this fraction of its signal;    0 .. 1
                            1 = flat
``lighting``         vision the scene's lights dim by 70 % x severity and turn warm         0 .. 1
                            (tungsten-like tint; 1 = 30 % intensity, blue at 45 %)
``occlusion``        vision a distractor (an upright flat box, floating between head and  0 .. 1
                            target, 70 % of the way) hides this fraction of the target's
                            width from the head camera
``gaze_noise``       vision extra white measurement noise of the eye tracker, deg sd per   >= 0
                            axis (the tracker's own 0.03 deg stays)
``gaze_dropout``     vision extra dropouts per minute (pupil lost for 100-300 ms each;     >= 0
                            the tracker's own 3 / min and blinks stay)
``calibration_drift`` vision headset slippage: ``sim.gaze`` drift severity, 1 = 0.5 deg   >= 0
                            per minute of session time
==================== ====== ============================================================= =========

The artifacts apply to the *test* trials: the decoders are trained (and the fusion rules'
reliabilities calibrated) on clean training trials, the realistic case; ``in_training`` applies
them to the training trials too.  Only the severities, never the generators' seeds, change: a
run at severity 0 is the clean run, bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Dict, Mapping, Optional, Tuple

import numpy as np


@dataclass(frozen=True)
class Factor:
    name: str
    side: str  # "emg" or "vision"
    unit: str
    maximum: float = math.inf
    doc: str = ""


FACTORS: Dict[str, Factor] = {f.name: f for f in (
    Factor("electrode_shift", "emg", "cm", doc="electrode shift"),
    Factor("fatigue", "emg", "fatigue level", doc="muscle fatigue"),
    Factor("motion_artifacts", "emg", "x 150 uV transients", doc="motion artifacts"),
    Factor("emg_noise", "emg", "uV RMS", doc="EMG amplifier noise"),
    Factor("dead_channel", "emg", "fraction lost", 1.0, doc="a dead EMG channel"),
    Factor("lighting", "vision", "dimming / tint", 1.0, doc="lighting change"),
    Factor("occlusion", "vision", "fraction of target width", 1.0, doc="occlusion by a distractor"),
    Factor("gaze_noise", "vision", "deg sd", doc="gaze noise"),
    Factor("gaze_dropout", "vision", "dropouts / min", doc="gaze dropout"),
    Factor("calibration_drift", "vision", "x 0.5 deg/min", doc="gaze calibration drift"),
)}


def check_artifacts(levels: Mapping[str, Any], what: str = "--artifact") -> Dict[str, float]:
    """Validated ``{factor: severity}`` without the factors at 0 (so a clean run has ``{}``)."""
    out: Dict[str, float] = {}
    for name, value in dict(levels or {}).items():
        if name not in FACTORS:
            raise ValueError(f"{what}: unknown factor {name!r}; factors are {', '.join(FACTORS)}")
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{what}: {name} needs a number, got {value!r}") from None
        f = FACTORS[name]
        if not math.isfinite(x) or x < 0 or x > f.maximum:
            bound = f"0 .. {f.maximum:g}" if math.isfinite(f.maximum) else ">= 0"
            raise ValueError(f"{what}: {name} severity must be {bound} ({f.unit}), got {value!r}")
        if x > 0:
            out[name] = x
    return dict(sorted(out.items()))


#: the factors that change only what the camera draws (a replay's recorded EMG and gaze take no other)
RENDER_ONLY = ("lighting", "occlusion")


def check_replayable(levels: Mapping[str, float], what: str = "--artifact") -> None:
    signal = [a for a in levels if a not in RENDER_ONLY]
    if signal:
        raise ValueError(f"{what}: a replay's EMG and gaze are recorded; {', '.join(signal)} cannot apply to it "
                         f"(only {' and '.join(RENDER_ONLY)})")


def parse_artifact(text: str) -> Tuple[str, float]:
    """``NAME=LEVEL`` (the CLI form) -> (name, level), validated."""
    name, sep, level = str(text).partition("=")
    if not sep:
        raise ValueError(f"--artifact: expected NAME=LEVEL, got {text!r}")
    checked = check_artifacts({name.strip(): level.strip()})
    return name.strip(), checked.get(name.strip(), 0.0)


def emg_config(base, levels: Mapping[str, float]):
    """``sim.emg.EmgSynthConfig`` ``base`` with the EMG factors of ``levels`` applied."""
    changes: Dict[str, Any] = {}
    if "electrode_shift" in levels:
        changes.update(electrode_shift_cm=float(levels["electrode_shift"]), electrode_shift_session=0)
    if "fatigue" in levels:
        changes["fatigue"] = float(levels["fatigue"])
    if "motion_artifacts" in levels:
        changes["motion_artifact"] = float(levels["motion_artifacts"])
    if "emg_noise" in levels:
        changes["noise_floor_uv"] = float(math.hypot(base.noise_floor_uv, levels["emg_noise"]))
    if "dead_channel" in levels:
        changes.update(bad_channel=float(levels["dead_channel"]), bad_channel_mode="dead", bad_channel_session=0)
    return dataclasses.replace(base, **changes) if changes else base


def gaze_config(base, levels: Mapping[str, float]):
    """``sim.gaze.GazeConfig`` ``base`` with the gaze factors of ``levels`` applied."""
    changes: Dict[str, Any] = {}
    if "gaze_noise" in levels:
        changes["noise_deg"] = float(base.noise_deg + levels["gaze_noise"])
    if "gaze_dropout" in levels:
        changes["dropout_rate"] = float(base.dropout_rate + levels["gaze_dropout"])
    if "calibration_drift" in levels:
        changes["drift_severity"] = float(levels["calibration_drift"])
    return dataclasses.replace(base, **changes) if changes else base


#: the colour the lights turn at lighting severity 1 (relative RGB; a tungsten-like warm tint)
WARM_TINT = np.array([1.0, 0.72, 0.45])
#: how much of the lights' intensity is gone at lighting severity 1
DIMMING = 0.7
#: where the distractor stands on the line from the head camera to the target (fraction of the way)
OCCLUDER_AT = 0.7
OCCLUDER_RGBA = (0.70, 0.25, 0.20, 1.0)
OCCLUDER_DEPTH = 0.012  # half thickness, m


def scene_decorator(levels: Mapping[str, float], scene, target: str) -> Optional[Callable]:
    """A ``sim.render.Renderer`` decorator (``decorate(mjv_scene, model, data)``) drawing the
    vision factors of ``levels`` for the trial of object ``target``, or None when there are none.
    Both only change what the camera sees: the physics, the gaze and the EMG are untouched."""
    light = float(levels.get("lighting", 0.0))
    occl = float(levels.get("occlusion", 0.0))
    if light <= 0 and occl <= 0:
        return None
    handles = scene.objects[target]

    def decorate(scn, model, data) -> None:
        if light > 0:
            _relight(scn, light)
        if occl > 0:
            _add_occluder(scn, model, data, handles, scene.camera_id, occl)

    return decorate


def _relight(scn, severity: float) -> None:
    gain = (1.0 - DIMMING * severity) * (1.0 + (WARM_TINT - 1.0) * severity)
    for i in range(scn.nlight):
        lt = scn.lights[i]
        lt.diffuse = np.asarray(lt.diffuse) * gain
        lt.ambient = np.asarray(lt.ambient) * gain
        lt.specular = np.asarray(lt.specular) * gain


_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)


def target_extent(model, data, handles) -> Tuple[np.ndarray, float, float]:
    """(centre, horizontal radius, half height) of the world box around an object's geoms (their
    own bounding boxes, posed)."""
    pts = []
    for g in handles.geoms:
        c, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        local = c + _CORNERS * half
        pts.append(data.geom_xpos[g] + local @ data.geom_xmat[g].reshape(3, 3).T)
    pts = np.concatenate(pts)
    lo, hi = pts.min(0), pts.max(0)
    centre = 0.5 * (lo + hi)
    radius = float(0.5 * max(hi[0] - lo[0], hi[1] - lo[1]))
    return centre, radius, float(0.5 * (hi[2] - lo[2]))


def occluder_pose(cam: np.ndarray, centre: np.ndarray, radius: float, half_height: float,
                  severity: float) -> Tuple[np.ndarray, float, float]:
    """(position, half width, half height) of an upright distractor ``OCCLUDER_AT`` of the way
    from the camera to the target, as wide as the target seen from the camera, moved sideways so
    that it covers ``severity`` of the target's width."""
    v = centre - cam
    lateral = np.cross(v, [0.0, 0.0, 1.0])
    n = np.linalg.norm(lateral)
    lateral = lateral / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    scale = OCCLUDER_AT  # similar triangles: the same angular size at this fraction of the distance
    r_o = radius * scale
    pos = cam + OCCLUDER_AT * v + lateral * (1.0 - severity) * 2.0 * r_o
    return pos, r_o, half_height * scale * 1.2


def _add_occluder(scn, model, data, handles, camera_id: int, severity: float) -> None:
    import mujoco

    if scn.ngeom >= scn.maxgeom:
        raise RuntimeError("no room in the render scene for the occluder (maxgeom)")
    centre, radius, half = target_extent(model, data, handles)
    pos, r_o, h_o = occluder_pose(np.asarray(data.cam_xpos[camera_id]), centre, radius, half, severity)
    # a flat box facing the camera (a book, a cereal box): its own grasp type is not the
    # target's in general, so the detector is misled rather than merely blinded
    v = centre - np.asarray(data.cam_xpos[camera_id])
    fwd = np.array([v[0], v[1], 0.0])
    fwd /= max(np.linalg.norm(fwd), 1e-9)
    side = np.cross([0.0, 0.0, 1.0], fwd)
    rot = np.column_stack([side, fwd, [0.0, 0.0, 1.0]])
    geom = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(geom, int(mujoco.mjtGeom.mjGEOM_BOX), np.array([r_o, OCCLUDER_DEPTH, h_o]), pos,
                        rot.reshape(-1), np.asarray(OCCLUDER_RGBA, np.float32))
    # a decoration of its own: drawn in the segmentation pass too (as no entity), never a model geom
    geom.category = int(mujoco.mjtCatBit.mjCAT_DECOR)
    geom.objtype = int(mujoco.mjtObj.mjOBJ_UNKNOWN)
    geom.objid = -1
    geom.segid = scn.ngeom
    scn.ngeom += 1
