"""Recorded sessions in the closed loop: a trial whose EMG and gaze come from a recording.

``ReplaySensors`` serves one recorded trial step by step with the interface of
``envs.sensors.TrialSensors`` (so the closed loop, the policies and the environment need no
change): the EMG samples and gaze samples of each 32 ms control step come from the session, in
the trial's own time from its cue; head-camera frames are still rendered from the live scene
(a recording cannot show what this simulated hand does).  ``replay_setup`` draws the trial's
physical setup (object, cells, placement) for the recorded trial and makes the simulated
person's arm follow the recorded phase events (``sim.motion.TrialTiming.following``).

A recording cannot wait: the person's plan is the recorded one, so replayed trials run with
``grip_wait_s = 0`` (the stepper's waiting would desynchronise arm and signals).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from envs.sensors import StepObservation
from intent.fileio import file_sha256
from intent.sessions import Session, Trial, trial_samples
from sim import protocol
from sim.trial import STEPS_PER_CONTROL, TrialStepper

#: recorded phase events -> the motion plan's onsets
PLAN_ONSETS = {"reach": "reach_onset", "grasp": "grasp_onset", "return": "release_onset", "rest_post": "rest_onset"}


def recorded_onsets(session: Session, trial: Trial) -> Dict[str, float]:
    """The trial's recorded phase onsets in seconds from its cue (``t_start`` when it has no cue
    event), keyed like ``sim.motion.TrialMotion.events``."""
    ev = session.events_of(trial.index)
    missing = [k for k in PLAN_ONSETS if k not in ev]
    if missing:
        raise ValueError(f"{session.source}: trial {trial.index} has no {missing} event(s); replaying a trial "
                         "in the closed loop needs its phase events")
    cue = ev.get("cue", trial.t_start)
    return {plan: ev[k] - cue for k, plan in PLAN_ONSETS.items()}


def replay_setup(preshapes, spec, session: Session, trial: Trial, subject, seed: int):
    """``sim.trial.setup_trial`` for a recorded trial: its object ``spec``, session and
    repetition (hence cells), with the arm following the recorded phase events."""
    from sim.trial import setup_trial

    if spec.name != trial.object:
        raise ValueError(f"trial {trial.index} of {session.source} is of {trial.object!r}, not {spec.name!r}")
    if spec.label != trial.label:
        raise ValueError(f"trial {trial.index} of {session.source}: label {trial.label} but {spec.name!r} is "
                         f"labelled {spec.label} in the catalog")
    return setup_trial(preshapes, spec, session.session, trial.repetition, subject, seed,
                       phase_onsets=recorded_onsets(session, trial))


class ReplaySensors:
    """One recorded trial's EMG and gaze, read step by step (``TrialSensors``' interface)."""

    def __init__(self, stepper: TrialStepper, session: Session, trial: Trial,
                 frame: Optional[Callable[[], np.ndarray]] = None, vision_every: int = 2) -> None:
        if vision_every < 1:
            raise ValueError(f"vision_every must be >= 1 control steps, got {vision_every}")
        if stepper.grip_wait_s > 0:
            raise ValueError("a replayed trial cannot wait for the grip (grip_wait_s must be 0)")
        self.stepper = stepper
        self.setup = stepper.setup
        self.frame = frame
        self.vision_every = int(vision_every)
        self.fs = float(session.fs)
        cue = session.events_of(trial.index).get("cue", trial.t_start)
        rows = trial_samples(session, trial)
        self._emg = session.emg[rows]
        self._emg_rel = session.emg_t[rows] - cue
        g = (session.gaze_t >= trial.t_start) & (session.gaze_t < trial.t_end)
        self._gaze_t = session.gaze_t[g] - cue
        self._gaze_xy = session.gaze_xy[g]
        self._gaze_c = session.gaze_confidence[g]
        self._emg_pos = 0
        self._n_channels = session.emg.shape[1]

    @property
    def n_channels(self) -> int:
        return self._n_channels

    def observe(self, step: int) -> StepObservation:
        st = self.stepper
        if st.delay_steps:
            raise RuntimeError("the stepper delayed the plan; a recording cannot follow")
        dt = protocol.PHYSICS_DT
        t0, t1 = step * STEPS_PER_CONTROL * dt, st.k * dt
        # the samples before t1 on the recording's own stamps (regular sampling: round(t1 fs))
        end = int(np.searchsorted(self._emg_rel, (round(t1 * self.fs) - 0.5) / self.fs, side="left"))
        emg = self._emg[self._emg_pos:end]
        self._emg_pos = max(self._emg_pos, end)
        sel = (self._gaze_t >= t0 - 1e-9) & (self._gaze_t < t1 - 1e-9)
        frame = frame_t = None
        if self.frame is not None and step % self.vision_every == 0:
            frame = self.frame()
            frame_t = t1
        hand = st.hand
        return StepObservation(step, t0, t1, emg.copy(), self.fs, self._gaze_t[sel].copy(), self._gaze_xy[sel].copy(),
                               self._gaze_c[sel].copy(), frame, frame_t, hand.positions(st.scene.data),
                               hand.latched.copy())

    def gaze_at(self, t: float) -> Tuple[np.ndarray, float]:
        i = int(np.clip(np.searchsorted(self._gaze_t, t, side="right") - 1, 0, max(len(self._gaze_t) - 1, 0)))
        if len(self._gaze_t) == 0:
            return np.full(2, np.nan), 0.0
        return self._gaze_xy[i].copy(), float(self._gaze_c[i])


# --- a folder of recorded sessions as a protocol run's data -------------------------------------

class ReplaySet:
    """The recorded sessions of a folder (``*.npz`` session files, one per subject and session)
    as a protocol run's plan: its subjects (indices: the sessions' own simulator subject index
    when they are synthetic, else the sorted subject ids' order), objects (in the order they
    first appear), sessions, test trials (``split == "test"``; sessions without a split use the
    protocol's 4/2 split) and training trials."""

    def __init__(self, folder: "str | Path") -> None:
        from intent.sessions import read_session

        self.folder = Path(folder)
        paths = sorted(self.folder.glob("*.npz"))
        if not paths:
            raise ValueError(f"{self.folder}: no session files (*.npz) to replay")
        self.paths: Dict[Tuple[int, str], Path] = {}
        self.trials: Dict[Tuple[int, str], List[Trial]] = {}
        self.checksums: Dict[str, str] = {}
        metas = []
        for p in paths:
            s = read_session(p)  # verified: format, checksum, fields
            metas.append((p, s.subject, s.session, s.info.get("subject"), s.trials, s.info.get("seed")))
            self.checksums[p.name] = file_sha256(p)
        ids = sorted({m[1] for m in metas})
        synthetic = all(isinstance(m[3], int) for m in metas)
        index = {m[1]: int(m[3]) for m in metas} if synthetic else {sid: i for i, sid in enumerate(ids)}
        seeds = {m[5] for m in metas}
        self.seed: Optional[int] = seeds.pop() if len(seeds) == 1 and None not in seeds else None
        objects: List[str] = []
        for p, sid, sess, _, trials, _ in metas:
            key = (index[sid], sess)
            if key in self.paths:
                raise ValueError(f"{p}: a second session {sess!r} of subject {sid!r} (also {self.paths[key]})")
            self.paths[key] = p
            self.trials[key] = trials
            for t in trials:
                if t.object not in objects:
                    objects.append(t.object)
        self.subject_ids = {index[sid]: sid for sid in ids}
        self.subjects = sorted(self.subject_ids)
        self.objects = tuple(objects)
        self.sessions = tuple(sorted({k[1] for k in self.paths}, key=lambda s: (s != "cw", s)))

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(self.checksums, sort_keys=True).encode()).hexdigest()

    def split_of(self, subject: int, session: str, trial: Trial, seed: int, object_index: int) -> str:
        if trial.split:
            return trial.split
        return "test" if trial.repetition in protocol.test_trials(seed, subject, session, object_index) else "train"

    def trial(self, subject: int, session: str, object_name: str, repetition: int) -> Trial:
        for t in self.trials[(subject, session)]:
            if t.object == object_name and t.repetition == repetition:
                return t
        raise KeyError(f"{self.paths[(subject, session)]}: no trial of {object_name!r} repetition {repetition}")



def write_replay_training(rs: ReplaySet, root: "str | Path", seed: int, catalog_index: Dict[str, int],
                          progress: Optional[Callable[[], None]] = None) -> Dict[str, Any]:
    """The training trials (and MVC recordings) of every replayed session as the EMG recordings
    the decoders train on, laid out like ``envs.emg_recordings.write_dataset``'s folder (float32
    samples, subject ids ``s<index>``); reused when the sessions are the same.  Returns the
    manifest (its ``key`` identifies the training data)."""
    from envs.emg_recordings import MANIFEST, load_manifest, write_manifest
    from intent.emg.dataset import write_recording
    from intent.sessions import read_session, trial_recordings

    root = Path(root)
    key = {"replay": rs.fingerprint(), "seed": int(seed), "dtype": "float32", "version": 1}
    old = load_manifest(root)
    if old is not None and old.get("key") == key:
        return old
    (root / MANIFEST).unlink(missing_ok=True)
    files = []
    written: List[str] = []
    mvc_done = set()
    for (subject, session), path in sorted(rs.paths.items()):
        s = read_session(path)
        sid = f"s{subject}"
        train = [t.index for t in s.trials
                 if rs.split_of(subject, session, t, seed, catalog_index.get(t.object, 0)) == "train"]
        recs = trial_recordings(s, train)
        for i, rec in enumerate(recs):
            rec.subject, rec.emg = sid, rec.emg.astype(np.float32)
            if i >= len(train):  # the MVC recordings: once per subject
                if subject in mvc_done:
                    continue
                rec.session = rs.sessions[0]
                rel = Path(sid) / "mvc" / f"mvc_{s.mvc[i - len(train)].muscle}.npz"
            else:  # named as write_dataset names them, so the decoders see the same order
                t = s.trials[train[i]]
                rel = Path(sid) / session / f"{catalog_index[t.object]:04d}_{t.object}_t{t.repetition}.npz"
                files.append({"file": str(rel), "subject": sid, "session": session, "trial": t.index})
                if progress:
                    progress()
            write_recording(root / rel, rec)
            written.append(str(rel))
        mvc_done.add(subject)
    manifest = {"format": "graspfusion replayed training recordings", "key": key, "trials": files,
                "sessions": {k: str(v) for k, v in rs.checksums.items()}}
    return write_manifest(root, manifest, written)
