"""Rendered egocentric frames of protocol trials for the vision module: RGB from the head camera,
per-pixel entities and boxes from segmentation rendering, the grasp label of every visible object,
the trial phase, and the synthetic gaze at the frame's time (DESIGN.md section 6).

Frames come from physical trials (:func:`sim.trial.run_trial`, the prosthesis commanded by a
perfect decoder), so the hand really is in the picture and occludes the object while it holds
it.  A trial may get distractor objects on grid cells that the trial does not use (neither its
start nor its destination cell), so that picking the gazed object matters; they stand on the
table for the whole trial (physics included: the hand can touch them).

:class:`Scene.place` parks every other object, so distractors are put on the table by
:func:`place_extra` after the trial's start (``run_trial``'s first ``on_step``).

Randomness: distractors come from ``rng_for(seed, "vision", subject, session, object_index,
trial)``; trial noise, colours and gaze from their own streams (sim.trial, sim.gaze).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import mujoco
import numpy as np

from intent.taxonomy import PHASE_COLUMNS, PHASE_IDS
from sim import protocol
from sim.catalog import ObjectSpec
from sim.gaze import GazeSynth, GazeTrace
from sim.protocol import Subject, rng_for, session_index
from sim.render import Renderer, object_boxes
from sim.scene import Scene
from sim.trial import TrialOutcome, oracle_commands, random_colors, run_trial, setup_trial

CAMERA_RATE = 60.0  # Hz, the world camera of the paper's headset
DISTRACTOR_XY_SD = 0.01  # m, scatter of a distractor about its cell centre

# entity codes of FrameSample.entity (objects follow from OBJECT0 in FrameSample.names order)
BACKGROUND, TABLE, HAND, OBJECT0 = 0, 1, 2, 3


@dataclass
class Distractor:
    spec: ObjectSpec
    cell: int
    xy: np.ndarray
    yaw: float
    colors: Tuple[Tuple[float, float, float], Tuple[float, float, float]]


@dataclass
class FrameSample:
    """One rendered frame.  ``entity`` codes: 0 background, 1 table, 2 hand, ``3 + i`` object
    ``names[i]`` (every object of the trial, visible or not); ``boxes[name]`` exists for the
    visible ones (x0, y0, x1, y1, x1/y1 exclusive, with its pixel count)."""

    rgb: np.ndarray
    entity: np.ndarray
    names: List[str]
    labels: List[int]
    boxes: Dict[str, Tuple[Tuple[int, int, int, int], int]]
    target: str
    step: int
    t: float
    phase: int  # intent.taxonomy.PHASE_IDS
    column: int  # index into PHASE_COLUMNS (rest before / after the movement apart)
    gaze_xy: np.ndarray  # (2,) normalised, origin bottom-left (sim.gaze)
    gaze_confidence: float
    gaze_target: int  # sim.gaze TARGET_* of the sample


@dataclass
class TrialFrames:
    frames: List[FrameSample]
    outcome: TrialOutcome
    gaze: GazeTrace
    distractors: List[Distractor] = field(default_factory=list)
    key: Tuple[int, int, int, int] = (0, 0, 0, 0)  # subject, session index, object index, trial


def place_extra(scene: Scene, name: str, xy: Sequence[float], yaw_deg: float) -> None:
    """Stand object ``name`` on the table at ``xy`` without parking the others (what
    :meth:`Scene.place` does for a single object)."""
    h = scene.objects[name]
    yaw = math.radians(yaw_deg)
    d = scene.data
    d.qpos[h.qpos: h.qpos + 3] = [xy[0], xy[1], protocol.TABLE_HEIGHT + 1e-4]
    d.qpos[h.qpos + 3: h.qpos + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    d.qvel[h.dof: h.dof + 6] = 0.0
    if scene.parked:
        scene.model.body_gravcomp[h.body] = 0.0


def phase_column(phase: np.ndarray, t: np.ndarray, reach_onset: float) -> np.ndarray:
    """PHASE_COLUMNS index of each sample: rest before the reach is ``rest_pre``, after ``rest_post``."""
    phase = np.asarray(phase)
    col = np.asarray(phase, int).copy()  # rest 0, reach 1, grasp 2, return 3
    col[(phase == PHASE_IDS["rest"]) & (np.asarray(t) >= reach_onset)] = PHASE_COLUMNS.index("rest_post")
    return col


def draw_distractors(rng: np.random.Generator, pool: Sequence[ObjectSpec], target: ObjectSpec,
                     start_cell: int, dest_cell: int, n: int) -> List[Distractor]:
    """``n`` objects of ``pool`` (never the target) on distinct cells other than start and
    destination, with random colours and yaw."""
    free = [c for c in range(protocol.N_CELLS) if c not in (start_cell, dest_cell)]
    n = min(int(n), len(free))
    if n <= 0:
        return []
    candidates = [s for s in pool if s.name != target.name]
    cells = rng.choice(free, size=n, replace=False)
    picks = rng.choice(len(candidates), size=n, replace=False)
    out = []
    for c, p in zip(cells, picks):
        spec = candidates[int(p)]
        xy = protocol.cell_xy(int(c)) + rng.normal(0.0, DISTRACTOR_XY_SD, 2)
        yaw = spec.yaw + float(rng.normal(0.0, 15.0))
        out.append(Distractor(spec, int(c), xy, yaw, random_colors(rng)))
    return out


class FrameRenderer:
    """Renders frames of trials in one multi-object scene (compiled once).

    ``objects``: every object that can be a target or a distractor.  ``width`` is the render
    width (height 9/16 of it, the camera's 16:9).
    """

    def __init__(self, objects: Sequence[ObjectSpec], width: int = 320, height: Optional[int] = None,
                 gaze_config=None):
        self.objects = list(objects)
        self.scene = Scene(self.objects)
        self.renderer = Renderer(self.scene, width=width, height=height)
        self.gaze = GazeSynth(self.scene, gaze_config)
        labels = self.renderer.labels
        self._obj_entity = {name: labels.id_of(name) for name in self.scene.objects}

    @property
    def size(self) -> Tuple[int, int]:
        return self.renderer.width, self.renderer.height

    def close(self) -> None:
        self.renderer.close()

    def trial(self, spec: ObjectSpec, session: str, trial: int, subject: Subject, seed: int,
              frame_times: Optional[Sequence[float]] = None, n_distractors: int = 0,
              distractor_pool: Optional[Sequence[ObjectSpec]] = None, session_time: float = 0.0) -> TrialFrames:
        """Run one physical trial and render frames at ``frame_times`` (s from the cue; default
        every frame of the 60 Hz camera), with ``n_distractors`` objects on unused cells."""
        scene = self.scene
        setup = setup_trial(scene.preshapes, spec, session, trial, subject, seed)
        mo = setup.motion
        key = (subject.index, session_index(session), spec.index, trial)
        rng = rng_for(seed, "vision", *key)
        pool = distractor_pool if distractor_pool is not None else self.objects
        distractors = draw_distractors(rng, pool, spec, setup.start_cell, setup.dest_cell, n_distractors)
        gaze = self.gaze.trial(setup, seed, session_time)
        if frame_times is None:
            frame_times = np.arange(int(mo.n * mo.dt * CAMERA_RATE)) / CAMERA_RATE
        steps = sorted({int(min(mo.n - 1, max(0, round(t / mo.dt)))) for t in frame_times})
        wanted = set(steps)
        names = [spec.name] + [d.spec.name for d in distractors]
        labels = [spec.label] + [d.spec.label for d in distractors]
        entity_of = np.zeros(len(self.renderer.labels.names), np.uint8)
        entity_of[self.renderer.labels.id_of("table")] = TABLE
        entity_of[self.renderer.labels.id_of("hand")] = HAND
        for i, n in enumerate(names):
            entity_of[self._obj_entity[n]] = OBJECT0 + i
        columns = phase_column(mo.phase, np.arange(mo.n) * mo.dt, mo.events["reach_onset"])
        frames: List[FrameSample] = []
        m, d = scene.model, scene.data

        def on_step(k: int) -> None:
            if k == 0 and distractors:
                for dd in distractors:
                    place_extra(scene, dd.spec.name, dd.xy, dd.yaw)
                    scene.set_colors(dd.spec.name, *dd.colors)
                mujoco.mj_forward(m, d)
            if k in wanted:
                fr = self.renderer.render(rgb=True, segmentation=True)
                ent = entity_of[self.renderer.labels.entities(fr.segmentation)]
                boxes = {n: (b.box, b.pixels) for n, b in object_boxes(fr.segmentation, self.renderer.labels,
                                                                        names).items()}
                t = k * mo.dt
                gi = int(gaze.index_at(t))
                frames.append(FrameSample(fr.rgb, ent, names, labels, boxes, spec.name, k, t, int(mo.phase[k]),
                                          int(columns[k]), gaze.xy[gi].copy(), float(gaze.confidence[gi]),
                                          int(gaze.target[gi])))

        outcome, _ = run_trial(scene, setup, oracle_commands(mo, spec.label), on_step=on_step)
        return TrialFrames(frames, outcome, gaze, distractors, key)
