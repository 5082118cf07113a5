"""What a real rig records while the simulated person does one trial, served one 32 ms control
step at a time: the raw EMG samples of the step, the eye tracker's gaze samples of the step and,
at the vision rate, a head-camera frame rendered from the live scene (so the prosthesis really
occludes the object it holds).

EMG and gaze come from the person's own plan (``sim.emg``, ``sim.gaze``), never from the
prosthesis: the person's muscles and eyes do what they meant to do.  When the person waits for
the grip (``TrialStepper(grip_wait_s > 0)``) the plan runs later from the planned lift on; the
signals are then regenerated from the delayed plan and continue from the current sample (the
generators are seeded per trial, so the noise stays that trial's).

:class:`StepObservation` carries no ground truth: it is all a decoder policy ever sees.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Tuple

import numpy as np

from sim import protocol
from sim.gaze import GazeSynth, GazeTrace
from sim.trial import STEPS_PER_CONTROL, TrialSetup, TrialStepper


@dataclass(frozen=True)
class StepObservation:
    """One control step's sensor data, times in seconds from the trial's cue.

    ``emg`` (samples, channels) volts of ``[t0, t1)``; ``gaze_t`` / ``gaze_xy`` (normalised,
    origin bottom-left) / ``gaze_confidence`` the tracker samples of ``[t0, t1)``; ``frame`` the
    head-camera RGB image captured at ``frame_t`` (None on steps without a frame);
    ``hand_positions`` the prosthesis' motor positions (rad) and ``hand_latched`` which motors
    hold (its own encoders, as a real hand reports them)."""

    step: int
    t0: float
    t1: float
    emg: np.ndarray
    emg_fs: float
    gaze_t: np.ndarray
    gaze_xy: np.ndarray
    gaze_confidence: np.ndarray
    frame: Optional[np.ndarray]
    frame_t: Optional[float]
    hand_positions: np.ndarray
    hand_latched: np.ndarray


class TrialSensors:
    """EMG stream, gaze trace and head camera of one trial, read step by step.

    ``emg_model`` is a ``sim.emg.SubjectEmg``; ``gaze`` a ``GazeSynth`` of the scene;
    ``frame`` returns the head camera's RGB image of the scene as it is now (e.g.
    ``envs.world.World.render``; None: no frames), called at the end of every ``vision_every``-th
    control step; ``session_time`` the trial's
    cue on the session clock (fatigue, drift).
    """

    def __init__(self, stepper: TrialStepper, emg_model, gaze: GazeSynth,
                 frame: Optional[Callable[[], np.ndarray]] = None, vision_every: int = 2,
                 session_time: float = 0.0) -> None:
        if vision_every < 1:
            raise ValueError(f"vision_every must be >= 1 control steps, got {vision_every}")
        self.stepper = stepper
        self.setup: TrialSetup = stepper.setup
        self.emg_model = emg_model
        self.gaze_synth = gaze
        self.frame = frame
        self.vision_every = int(vision_every)
        self.session_time = float(session_time)
        self.fs = float(emg_model.config.fs)
        self._delay_seen = 0
        self._emg = self._emg_stream(self.setup.motion)
        self.gaze: GazeTrace = self._gaze(self.setup.motion)
        self._emg_pos = 0

    def _emg_stream(self, motion):
        s = self.setup
        return self.emg_model.trial(motion, s.spec, s.session, s.trial, session_time=self.session_time)

    def _gaze(self, motion) -> GazeTrace:
        import dataclasses

        return self.gaze_synth.trial(dataclasses.replace(self.setup, motion=motion), self.setup.seed, self.session_time)

    def _follow_plan(self) -> None:
        """The person waited for the grip: signals from the delayed plan, from now on."""
        st = self.stepper
        if st.delay_steps == self._delay_seen:
            return
        self._delay_seen = st.delay_steps
        stream = self._emg_stream(st.motion)
        stream.read(self._emg_pos)  # same trial seed: skip to where the recording is
        self._emg = stream
        self.gaze = self._gaze(st.motion)

    @property
    def n_channels(self) -> int:
        return len(self.emg_model.channels)

    def observe(self, step: int) -> StepObservation:
        """Sensor data of control step ``step`` (call right after the stepper advanced it)."""
        st = self.stepper
        self._follow_plan()
        dt = protocol.PHYSICS_DT
        t0, t1 = step * STEPS_PER_CONTROL * dt, st.k * dt
        n = int(round(t1 * self.fs)) - self._emg_pos
        emg = self._emg.read(max(n, 0))
        if len(emg) < n:  # the plan's recording is shorter than the trial (cannot happen without waiting)
            emg = np.vstack([emg, np.zeros((n - len(emg), self.n_channels))])
        self._emg_pos += n
        g = self.gaze
        sel = (g.t >= t0 - 1e-9) & (g.t < t1 - 1e-9)
        frame = frame_t = None
        if self.frame is not None and step % self.vision_every == 0:
            frame = self.frame()
            frame_t = t1
        hand = st.hand
        return StepObservation(step, t0, t1, emg, self.fs, g.t[sel].copy(), g.xy[sel].copy(),
                               g.confidence[sel].copy(), frame, frame_t, hand.positions(st.scene.data),
                               hand.latched.copy())

    def gaze_at(self, t: float) -> Tuple[np.ndarray, float]:
        """Latest gaze sample at or before ``t`` (for overlays)."""
        xy, c = self.gaze.at(np.array([t]))
        return xy[0], float(c[0])
