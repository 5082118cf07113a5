"""A simulated subject's session as an ``intent.sessions.Session``: the file a real rig would
have recorded, made from the simulator's own signals.

The EMG of each trial is ``sim.emg.SubjectEmg.trial`` of the trial's planned motion, its gaze
``sim.gaze.GazeSynth.trial``, both with the seeds and the session clock the closed-loop protocol
run uses (``envs.protocol_run``), so a session and a protocol run of the same seed hold the same
samples.  Trials are laid out on the protocol's clock (``sim.protocol.schedule``: 5 s of
instruction before each object's first trial, a 4 s cue interval); between trials the rig
records nothing, so the EMG and gaze streams have gaps there.  Events per trial: the cue and the
phase onsets of the plan (reach onset, grasp onset, release onset, rest onset).  The MVC
recordings of the subject (one per muscle) come with it, and so does the ground-truth phase of
every EMG sample (``emg_phase``; a real session has only the events).

World-camera frames (``frames=True``, off by default: rendering costs about 15 ms a frame) are
what the head camera saw while the prosthesis was driven by the true commands at the true onsets
(the ground-truth-timing policy: the scripted grasp), every ``vision_every``-th 32 ms control
step as in the protocol run, PNG-encoded (lossless: a decoded frame is the rendered image).  What
the camera sees depends on what the hand does, so a replay in which a decoder drives the hand
renders its own frames (``envs.replay``); recorded frames are for decoders that only listen (the
live decoder, ``envs.live``; offline evaluation of vision).
"""

from __future__ import annotations

from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from intent.fileio import package_versions
from intent.sessions import MvcRecording, Session, Trial

#: plan events (``sim.motion.TrialMotion.events``) written as the session's phase events
PLAN_EVENTS = {"reach": "reach_onset", "grasp": "grasp_onset", "return": "release_onset", "rest_post": "rest_onset"}


def synthesize_session(seed: int, subject: int, session: str, objects: Optional[Sequence[str]] = None,
                       emg_preset: str = "default", progress: Optional[Callable[[], None]] = None,
                       frames: bool = False, image_size: Tuple[int, int] = (480, 270),
                       vision_every: int = 2) -> Session:
    """Subject ``subject``'s session ``session`` ("cw" / "ccw") over ``objects`` (catalog names,
    default all 54, in that order) with seed ``seed``; ``progress()`` after each trial.
    ``frames``: record the head camera too (module doc), ``image_size`` (width, height) every
    ``vision_every`` control steps."""
    from envs.world import World
    from sim import protocol
    from sim.catalog import Catalog
    from sim.emg import EmgSynthConfig, SubjectEmg
    from sim.protocol import Subject
    from sim.trial import setup_trial

    if session not in protocol.SESSIONS:
        raise ValueError(f"session must be one of {protocol.SESSIONS}, got {session!r}")
    specs = Catalog().select(list(objects) if objects else None)
    config = EmgSynthConfig.preset(emg_preset)
    person = Subject.from_seed(seed, subject)
    model = SubjectEmg(config, person, seed, n_objects=len(specs))
    schedule = protocol.schedule([(o.name, o.label) for o in specs], (session,))
    emg: List[np.ndarray] = []
    emg_t: List[np.ndarray] = []
    emg_phase: List[np.ndarray] = []
    gaze_xy, gaze_c, gaze_t = [], [], []
    ev_t: List[float] = []
    ev_kind: List[str] = []
    ev_trial: List[int] = []
    trials: List[Trial] = []
    frame_t: List[float] = []
    frame_png: List[bytes] = []
    world = None
    for k, spec in enumerate(schedule):
        obj = specs[spec.object_index]
        if world is None or world.name != obj.name:
            if world is not None:
                world.close()
            world = World(obj, size=image_size)
        setup = setup_trial(world.scene.preshapes, obj, session, spec.trial, person, seed)
        tr = model.trial(setup.motion, obj, session, spec.trial, session_time=spec.t_start).result()
        t = spec.t_start + np.arange(len(tr.emg)) / tr.fs
        emg.append(tr.emg)
        emg_t.append(t)
        emg_phase.append(tr.phase)
        g = world.gaze.trial(setup, setup.seed, spec.t_start)
        gaze_xy.append(g.xy)
        gaze_c.append(g.confidence)
        gaze_t.append(spec.t_start + g.t)
        test = spec.trial in protocol.test_trials(seed, subject, session, obj.index)
        trials.append(Trial(index=k, object=obj.name, label=obj.label, repetition=spec.trial, t_start=spec.t_start,
                            t_end=spec.t_start + len(tr.emg) / tr.fs, start_cell=spec.start_cell,
                            target_cell=spec.dest_cell, split="test" if test else "train"))
        if frames:
            for t_f, png in _scripted_frames(world, setup, model, vision_every, spec.t_start):
                if t_f < spec.t_start + len(tr.emg) / tr.fs:  # the rig records during the trial only
                    frame_t.append(t_f)
                    frame_png.append(png)
        for kind, t_ev in [("cue", 0.0)] + [(name, setup.motion.events[e]) for name, e in PLAN_EVENTS.items()]:
            ev_t.append(spec.t_start + float(t_ev))
            ev_kind.append(kind)
            ev_trial.append(k)
        if progress:
            progress()
    if world is not None:
        world.close()
    mvc_parts = model.mvc_recordings()
    bounds = np.cumsum([0] + [len(e) for _, e in mvc_parts])
    order = np.argsort(ev_t, kind="stable")
    return Session(
        subject=f"s{subject}", session=session, emg=np.concatenate(emg), emg_t=np.concatenate(emg_t),
        fs=config.fs, channels=config.channels, gaze_xy=np.concatenate(gaze_xy),
        gaze_confidence=np.concatenate(gaze_c), gaze_t=np.concatenate(gaze_t),
        event_t=np.asarray(ev_t)[order], event_kind=np.asarray(ev_kind)[order],
        event_trial=np.asarray(ev_trial, dtype=np.int64)[order], trials=trials,
        emg_phase=np.concatenate(emg_phase), mvc_emg=np.concatenate([e for _, e in mvc_parts]),
        mvc=[MvcRecording(m, int(a), int(b)) for (m, _), a, b in zip(mvc_parts, bounds[:-1], bounds[1:])],
        info=_info(seed, subject, session, specs, emg_preset, config), emg_unit="V",
        source=f"synthetic s{subject} {session} seed {seed}", **_frame_fields(frames, frame_t, frame_png),
    )


def _scripted_frames(world, setup, emg_model, vision_every: int, t_start: float) -> List[Tuple[float, bytes]]:
    """(session time, PNG) of the head camera through one trial driven by the true commands."""
    import cv2

    from envs.closed_loop import run_closed_loop
    from envs.policy import GroundTruthTimingPolicy, TrialTruth
    from envs.sensors import TrialSensors
    from sim.trial import TrialStepper

    stepper = TrialStepper(world.scene, setup).start()
    sensors = TrialSensors(stepper, emg_model, world.gaze, world.render, vision_every, t_start)
    out: List[Tuple[float, bytes]] = []

    def keep(obs, _policy, _commands) -> None:
        if obs.frame is not None:
            ok, png = cv2.imencode(".png", np.ascontiguousarray(obs.frame[:, :, ::-1]))
            if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
                raise RuntimeError("PNG encoding of a head-camera frame failed")
            out.append((t_start + float(obs.frame_t), png.tobytes()))

    run_closed_loop(stepper, sensors, GroundTruthTimingPolicy(), TrialTruth(setup.spec.label, stepper.motion),
                    frame_sink=keep)
    return out


def _frame_fields(frames: bool, frame_t: List[float], frame_png: List[bytes]) -> Dict[str, Any]:
    if not frames:
        return {}
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in frame_png])]).astype(np.int64)
    return dict(frame_t=np.asarray(frame_t, float), frame_data=np.frombuffer(b"".join(frame_png), np.uint8).copy(),
                frame_offsets=offsets)


def _info(seed: int, subject: int, session: str, specs, preset: str, config) -> Dict[str, Any]:
    return {"source": "graspfusion simulator (envs.synthetic_sessions)", "seed": int(seed), "subject": int(subject),
            "session": session, "objects": [o.name for o in specs], "emg_preset": preset,
            "emg_config": config.to_dict(), "versions": package_versions()}
