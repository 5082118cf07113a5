"""The prosthetic hand's firmware: preshape, close with stall-and-hold, hold, open.

The preshape table (``assets/mjcf/preshapes.json``) is data: for every grasp label a posture of
the motors, which motors close and how far, the grip torque at which each closing motor latches,
and the hand-frame site that the object's approach point is brought to.  The controller slews the
servo set-points at the motors' speeds (a real prosthesis drive has a top speed) and, while
closing, latches a motor's set-point as soon as its torque reaches the grip threshold: a
non-backdrivable drive stops there and holds, instead of squeezing a small object out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import mujoco
import numpy as np

from intent.taxonomy import GRASP_LABELS, GRASP_NAMES, label_id
from sim.assets import AssetError, load_json

PRESHAPE_FILE = "preshapes.json"
HAND_PREFIX_BARE = ""  # element names in hand.xml compiled on its own (no scene prefix)
ACTUATORS: Tuple[str, ...] = ("wrist_rot", "index", "middle", "ring", "little", "thumb_rot", "thumb_flex", "spread")


@dataclass(frozen=True)
class GraspShape:
    """One row of the preshape table."""

    label: int
    posture: np.ndarray  # (n_act,) preshape set-points
    close: np.ndarray  # (n_act,) close targets, NaN = motor keeps its preshape
    grip: np.ndarray  # (n_act,) latch torque |N m|, NaN for motors that do not close
    site: np.ndarray  # (3,) hand-frame point brought to the object's approach point
    opposition: Optional[Tuple[str, str]] = None  # geoms that pinch the object (sim.grasp_sites)
    release: Optional[np.ndarray] = None  # (n_act,) goals on release, NaN = default (wider preshape)
    aim_margin: float = 0.004  # m, the hand is aimed for an object this much wider (clearance)

    @property
    def closing(self) -> np.ndarray:
        return ~np.isnan(self.close)


@dataclass(frozen=True)
class PreshapeTable:
    actuators: Tuple[str, ...]
    speed: np.ndarray  # rad/s per motor
    rest_posture: np.ndarray  # after a reset
    release: np.ndarray  # goals of an open command, NaN = motor keeps its goal
    shapes: Dict[int, GraspShape]
    path: str = ""

    def __getitem__(self, label: "int | str") -> GraspShape:
        lid = label_id(label)
        if lid not in self.shapes:
            raise KeyError(f"{self.path}: no preshape for label {lid} ({GRASP_NAMES[lid]})")
        return self.shapes[lid]


def _vector(path: str, entry: str, fieldname: str, value, n: int, allow_null: bool = False) -> np.ndarray:
    where = f"{path}: {entry}: field '{fieldname}'"
    if not isinstance(value, list) or len(value) != n:
        raise AssetError(f"{where}: must be a list of {n} values (one per motor), got {value!r}")
    out = np.empty(n)
    for i, v in enumerate(value):
        if v is None and allow_null:
            out[i] = np.nan
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v):
            out[i] = float(v)
        else:
            raise AssetError(f"{where}[{i}]: must be a number{' or null' if allow_null else ''}, got {v!r}")
    return out


def load_preshapes(path: str = PRESHAPE_FILE, ctrlrange: Optional[np.ndarray] = None) -> PreshapeTable:
    """Read and validate the preshape table; ``ctrlrange`` (n_act x 2, the actuated joints'
    ranges) checks that postures and close targets are reachable."""
    raw = load_json(path)
    if not isinstance(raw, dict):
        raise AssetError(f"{path}: top level must be an object")
    acts = raw.get("actuators")
    if acts != list(ACTUATORS):
        raise AssetError(f"{path}: field 'actuators': must be {list(ACTUATORS)} (the hand's motors), got {acts!r}")
    n = len(ACTUATORS)
    speed = _vector(path, "(table)", "speed", raw.get("speed"), n)
    if np.any(speed <= 0):
        raise AssetError(f"{path}: (table): field 'speed': motor speeds must be > 0 rad/s")
    rest_posture = _vector(path, "(table)", "rest", raw.get("rest"), n)
    release = _vector(path, "(table)", "release", raw.get("release"), n, allow_null=True)
    grasps = raw.get("grasps")
    if not isinstance(grasps, dict):
        raise AssetError(f"{path}: field 'grasps': must be an object keyed by grasp name")
    shapes: Dict[int, GraspShape] = {}
    for name, row in grasps.items():
        entry = f"grasp {name!r}"
        if name not in GRASP_NAMES or GRASP_NAMES.index(name) not in GRASP_LABELS:
            raise AssetError(f"{path}: {entry}: unknown grasp name; use one of {', '.join(GRASP_NAMES[1:])}")
        if not isinstance(row, dict):
            raise AssetError(f"{path}: {entry}: must be an object")
        posture = _vector(path, entry, "posture", row.get("posture"), n)
        close = _vector(path, entry, "close", row.get("close"), n, allow_null=True)
        grip = _vector(path, entry, "grip", row.get("grip"), n, allow_null=True)
        if not np.array_equal(np.isnan(close), np.isnan(grip)):
            raise AssetError(f"{path}: {entry}: fields 'close' and 'grip' must be null for the same motors")
        if np.any(grip[~np.isnan(grip)] <= 0):
            raise AssetError(f"{path}: {entry}: field 'grip': latch torques must be > 0")
        site = _vector(path, entry, "site", row.get("site"), 3)
        opposition = row.get("opposition")
        if opposition is not None:
            if (not isinstance(opposition, list) or len(opposition) != 2
                    or not all(isinstance(g, str) and g for g in opposition)):
                raise AssetError(f"{path}: {entry}: field 'opposition': must be two hand geom names, got {opposition!r}")
            opposition = tuple(opposition)
        if ctrlrange is not None:
            for fieldname, vec in (("posture", posture), ("close", close)):
                ok = np.isnan(vec) | ((vec >= ctrlrange[:, 0] - 1e-9) & (vec <= ctrlrange[:, 1] + 1e-9))
                if not ok.all():
                    i = int(np.flatnonzero(~ok)[0])
                    raise AssetError(
                        f"{path}: {entry}: field '{fieldname}[{i}]' ({ACTUATORS[i]} = {vec[i]}) outside the "
                        f"motor's range {ctrlrange[i].tolist()}"
                    )
        row_release = row.get("release")
        if row_release is not None:
            row_release = _vector(path, entry, "release", row_release, n, allow_null=True)
        aim_margin = row.get("aim_margin", 0.004)
        if isinstance(aim_margin, bool) or not isinstance(aim_margin, (int, float)) or not 0 <= aim_margin <= 0.03:
            raise AssetError(f"{path}: {entry}: field 'aim_margin': must be a number in [0, 0.03] m, got {aim_margin!r}")
        unknown = set(row) - {"posture", "close", "grip", "site", "opposition", "release", "aim_margin"}
        if unknown:
            raise AssetError(f"{path}: {entry}: unknown fields {sorted(unknown)}")
        shapes[GRASP_NAMES.index(name)] = GraspShape(GRASP_NAMES.index(name), posture, close, grip, site, opposition, row_release, float(aim_margin))
    missing = [GRASP_NAMES[i] for i in GRASP_LABELS if i not in shapes]
    if missing:
        raise AssetError(f"{path}: field 'grasps': missing preshapes for {', '.join(missing)}")
    return PreshapeTable(ACTUATORS, speed, rest_posture, release, shapes, str(path))


class HandController:
    """Stateful firmware of the prosthesis, stepped once per physics step.

    ``open()``, ``preshape(label)`` and ``close()`` set each motor's goal position.  :meth:`step`
    closes the position loop over the velocity-servo drives: the commanded speed is
    ``clip(gain * (goal - q), -speed, speed)``, so motors travel at their top speed and settle
    at the goal.  While closing, a motor that is commanded to move but has stalled against the
    object (slow, with a torque above ``CONTACT_TORQUE``) is latched: its goal is set just
    beyond where it stopped so that it holds the object with about the grip torque of the
    preshape table (more by the drive's stiffness times any spring-back of the finger after the
    stall, measured 1.3-1.6 x on a rigid bar), and stays there (stall-and-hold, as a
    non-backdrivable prosthesis drive).
    The controller reads only the hand's own sensors (motor positions, speeds, torques).
    """

    OPEN, PRESHAPE, CLOSE, DIRECT = "open", "preshape", "close", "direct"
    #: position-loop gain, 1/s (commanded speed per radian of error)
    POSITION_GAIN = 25.0
    #: torque (N m) above which a commanded motor that has slowed down counts as stalled
    CONTACT_TORQUE = 0.3
    #: a stalled motor moves slower than this fraction of its commanded speed
    STALL_SPEED_FRACTION = 0.3
    #: inrush blanking: no stall detection in the first moments of a close (the motor accelerates)
    BLANKING_S = 0.04

    def __init__(self, model: mujoco.MjModel, table: PreshapeTable, prefix: str = "hand/"):
        self.table = table
        self.act_ids = np.array([model.actuator(prefix + a).id for a in table.actuators])
        joints = model.actuator_trnid[self.act_ids, 0]
        self.qpos_adr = model.jnt_qposadr[joints]
        self.dof_adr = model.jnt_dofadr[joints]
        self.joint_range = model.jnt_range[joints].copy()
        self.kv = model.actuator_gainprm[self.act_ids, 0].copy()
        self.speed = table.speed.copy()
        self.mode = self.OPEN
        self.label = 0
        self.goal = table.rest_posture.copy()
        self.latched = np.zeros(len(self.act_ids), bool)
        self.close_time = 0.0

    # --- commands ---------------------------------------------------------------------------
    def reset(self, data: mujoco.MjData) -> None:
        """Hand open and at rest (the caller's reset sets the joints)."""
        self.mode, self.label = self.OPEN, 0
        self.goal = self.table.rest_posture.copy()
        self.latched[:] = False
        self.close_time = 0.0
        data.ctrl[self.act_ids] = 0.0

    #: on release, closing motors open this much (rad) beyond their preshape
    RELEASE_MARGIN = 0.15

    def open(self) -> None:
        """Release: the closing motors go back a little beyond the preshape they closed from (an
        aperture that cleared the object on the way in clears it on the way out, even if the
        object has shifted in the hand); other motors stay."""
        if self.label:
            shape = self.table[self.label]
            wider = shape.posture - self.RELEASE_MARGIN * np.sign(np.nan_to_num(shape.close) - shape.posture)
            if shape.release is not None:  # e.g. a hook straightens its fingers to let go
                wider = np.where(np.isnan(shape.release), wider, shape.release)
            wider = np.clip(wider, self.joint_range[:, 0], self.joint_range[:, 1])
            self.goal = np.where(shape.closing, wider, self.goal)
        self.mode, self.label = self.OPEN, 0
        self.latched[:] = False

    def relax(self) -> None:
        """Back to the rest posture (fingers and thumb flexion open; the thumb rotation,
        spread and wrist keep their position, so relaxing never sweeps the thumb around)."""
        self.mode, self.label = self.OPEN, 0
        self.goal = np.where(np.isnan(self.table.release), self.goal, self.table.release)
        self.latched[:] = False

    def preshape(self, label: "int | str") -> None:
        """Move to the posture of ``label``; ignored while closed (open first)."""
        shape = self.table[label]
        if self.mode == self.CLOSE:
            return
        self.mode, self.label = self.PRESHAPE, shape.label
        self.goal = shape.posture.copy()

    def close(self) -> None:
        """Close the motors of the current preshape; ignored unless a grasp is preshaped."""
        if self.mode != self.PRESHAPE:
            return
        shape = self.table[self.label]
        self.mode = self.CLOSE
        self.goal = np.where(shape.closing, shape.close, shape.posture)
        self.latched[:] = False
        self.close_time = 0.0

    def set_targets(self, goal: np.ndarray) -> None:
        """Direct position targets for every motor (a learned low-level controller): the
        position loop drives them at the motors' speeds, clipped to the joints' ranges; no
        preshape table and no stall-and-hold latching (the motors push until their torque limit)."""
        g = np.asarray(goal, dtype=float).reshape(-1)
        if g.shape != (len(self.act_ids),) or not np.all(np.isfinite(g)):
            raise ValueError(f"motor targets must be {len(self.act_ids)} finite numbers (one per motor), got {goal!r}")
        self.mode, self.label = self.DIRECT, 0
        self.goal = np.clip(g, self.joint_range[:, 0], self.joint_range[:, 1])
        self.latched[:] = False

    # --- firmware loop ----------------------------------------------------------------------
    def step(self, data: mujoco.MjData, dt: float) -> None:
        q = data.qpos[self.qpos_adr]
        if self.mode == self.CLOSE:
            self.close_time += dt
            if self.close_time >= self.BLANKING_S:
                self._detect_stall(data, q)
        data.ctrl[self.act_ids] = self.command_speed(q)

    def command_speed(self, q: np.ndarray) -> np.ndarray:
        return np.clip(self.POSITION_GAIN * (self.goal - q), -self.speed, self.speed)

    def _detect_stall(self, data: mujoco.MjData, q: np.ndarray) -> None:
        shape = self.table[self.label]
        v_cmd = self.command_speed(q)
        force = np.abs(data.actuator_force[self.act_ids])
        slow = np.abs(data.qvel[self.dof_adr]) < self.STALL_SPEED_FRACTION * np.abs(v_cmd)
        driving = np.abs(v_cmd) > 0.5 * self.speed
        newly = shape.closing & ~self.latched & driving & slow & (force >= self.CONTACT_TORQUE)
        if newly.any():
            # hold just beyond the stall point: the P-loop then asks for grip/kv of speed, which
            # the stalled velocity servo turns into the grip torque
            preload = np.nan_to_num(shape.grip) / (self.kv * self.POSITION_GAIN)
            hold = np.clip(q + np.sign(self.goal - q) * preload, self.joint_range[:, 0], self.joint_range[:, 1] + preload)
            self.latched |= newly
            self.goal = np.where(newly, hold, self.goal)

    # --- state ------------------------------------------------------------------------------
    def positions(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self.qpos_adr].copy()

    def at_goal(self, data: mujoco.MjData, tol: float = 0.05) -> bool:
        return bool(np.all(np.abs(self.positions(data) - self.goal) < tol))

    def grip_settled(self, data: mujoco.MjData, tol: float = 0.05) -> bool:
        """True once every closing motor has latched or reached its close target."""
        if self.mode != self.CLOSE:
            return False
        shape = self.table[self.label]
        done = self.latched | (np.abs(self.positions(data) - self.goal) < tol)
        return bool(np.all(done[shape.closing]))
