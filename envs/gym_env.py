"""``graspfusion/ProstheticGrasp-v0``: the closed-loop protocol as a Gymnasium environment.

The agent is the prosthesis' controller (or a whole decoder): every 32 ms it sees what a real rig
records, or the project's decoders' outputs, and commands the hand, while the simulated person
reaches for, grasps, carries and releases the object on their own plan.  The physics, the
person's signals and the judging are those of the protocol run (``sim.trial.TrialStepper``,
``envs.sensors``, ``envs.world``): one code path.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.sensors import StepObservation, TrialSensors
from intent.taxonomy import GRASP_LABELS, N_CLASSES, PHASES

N_MOTORS = 8
EMG_PER_STEP = 50
MAX_GAZE = 4  # 120 Hz gaze: 3 or 4 samples fall into a 32 ms step
COMMANDS = ("none", "close", "open", "relax")
#: close tolerance of the hand (success vs when the close acts, ms from the grasp onset), measured
#: with the true label and onsets otherwise (scripts/study_timing.py tolerance)
CLOSE_TOLERANCE_MS = (-2000, -400, -300, -200, -150, -100, -50, 0, 50, 100, 150, 200, 300, 450)
CLOSE_TOLERANCE = (0.0, 0.0, 0.115, 0.135, 0.308, 0.615, 0.904, 1.0, 0.981, 0.904, 0.865, 0.788, 0.481, 0.0)


def decoder_run_config(cache, subjects: int, objects: Sequence[str], sessions: Sequence[str], seed: int,
                       emg_preset: str = "default", vision_every: int = 2, detector: Optional[str] = None,
                       replay: Optional[str] = None):
    """The protocol-run configuration whose cached decoders (``cache``) an env's intent mode
    uses: the same subjects, objects, sessions and seed, so the models are trained on exactly
    the env's training trials."""
    from envs.protocol_run import RunConfig

    return RunConfig(preset="quick", out=str(cache), cache=str(cache), subjects=int(subjects), objects=tuple(objects),
                     sessions=tuple(sessions), seed=int(seed), emg_preset=emg_preset, vision_every=int(vision_every),
                     workers=1, detector=detector, progress=False, replay=replay).resolved()


class ProstheticGraspEnv(gym.Env):
    """Closed-loop grasping with a simulated transradial prosthesis driven by decoded intent.

    ## Description

    One episode is one protocol trial (4 s from the audio cue; longer when the person waits for
    the grip) of the paper's protocol (Zandigohar et al.): a synthetic subject reaches for the
    object in its start cell, grasps it with its own grasp, carries it to the destination cell,
    places it, releases it and returns to rest, on their own plan.  The agent commands the
    prosthetic hand every 32 ms; the hand physically grasps and carries the object, or fails to.
    With ``episode="object"`` an episode is all six trials of one object (P0 -> P1 -> ... -> P0).
    Trials are drawn from the seeded protocol (``seed``): subject, object, session and trial of
    the chosen ``split`` (the protocol's 4/2 train/test split), or fixed by ``reset(options=...)``.

    ## Action space

    ``action_mode="discrete"``: ``MultiDiscrete([14, 4])``

    | index | name | values |
    |---|---|---|
    | 0 | preshape | 0 keep the current preshape; 1..13 preshape to that grasp label (ignored while closed) |
    | 1 | command | 0 none, 1 close (stall-and-hold), 2 open, 3 relax (rest posture) |

    ``action_mode="continuous"``: ``Box(-1, 1, (8,), float32)``, each motor's position target
    mapped linearly onto its joint range (wrist_rot, index, middle, ring, little, thumb_rot,
    thumb_flex, spread); no preshape table and no stall-and-hold.  Actions act
    ``action_latency_s`` (12 ms: EMG decode + command, as the decoder policy's) after the start of
    the step they are given in.

    ## Observation space

    ``obs_mode="raw"`` (what a rig records; never ground truth):

    | key | space | contents |
    |---|---|---|
    | image | Box(0, 255, (H, W, 3), uint8) | head-camera RGB at the end of the step, ``image_size`` (W, H) |
    | gaze_xy | Box(-2, 3, (4, 2), float64) | the step's gaze samples, normalised image coordinates (Pupil's: origin bottom-left) |
    | gaze_confidence | Box(0, 1, (4,), float64) | tracker confidence (0 in blinks) |
    | gaze_valid | MultiBinary(4) | which of the 4 slots hold a sample this step |
    | emg | Box(-1, 1, (12, 50), float64) | the step's raw EMG samples (volts, channels x samples; zeros in the reset observation) |
    | hand_positions | Box(joint ranges, (8,), float64) | the prosthesis' motor positions (rad) |
    | hand_latched | MultiBinary(8) | motors holding by stall-and-hold |
    | time | Box(0, 8, (1,), float64) | seconds since the trial's cue |

    ``obs_mode="intent"`` (the project's decoders on those data: streaming EMG decoder, detector
    on 480 x 270 frames every ``vision_every`` steps with the paper's gaze selection, fusion):

    | key | space | contents |
    |---|---|---|
    | emg_gesture | Box(0, 1, (14,)) | EMG gesture probabilities (0 = rest) of the newest decision |
    | emg_phase | Box(0, 1, (4,)) | motion-phase probabilities (rest, reach, grasp, return) |
    | vision | Box(0, 1, (13,)) | gaze-selected vision evidence over labels 1..13 |
    | vision_missing | MultiBinary(1) | 1 when vision says nothing (blink, no box) |
    | fused | Box(0, 1, (13,)) | the ``fusion`` rule's output over labels 1..13 |
    | decided | MultiBinary(1) | 1 when an EMG decision exists (after the first 320 ms) |
    | hand_positions, hand_latched, time | as above | |

    ## Rewards

    ``success_reward`` (1.0) at the end of a trial that succeeded (lifted, carried, placed within
    3 cm of the destination cell, upright, never dropped, released), plus shaping, every term in
    ``info["reward_terms"]``: ``preshape_reward`` (0.01) per step of the true reach phase in
    which the hand holds the trial's grasp; ``timing_reward`` (0.5) x the measured close
    tolerance (``CLOSE_TOLERANCE``) at the step the hand closes; ``command_cost`` (0.01) per
    discrete command issued, or x the mean absolute change of the continuous targets.

    ## Starting state

    Hand open at rest beside the grid, the object in its start cell with the trial's pose
    noise and colours; the first observation is at the cue (time 0, no EMG yet).

    ## Episode end

    ``terminated`` after the trial (or the object's sixth trial) is judged; never truncated.
    ``info`` of every step: ``phase`` (true phase), ``true_label``, ``contact`` (hand on object),
    ``reward_terms``, ``trial`` (subject, session, object, trial), ``trial_start``; of the last
    step of a trial: ``success``, ``failure_reason``, ``margin_ms`` (actuation-time margin, None
    when undefined), ``close_offset_ms``, ``outcome`` and ``trial_result`` (what
    ``envs.report`` scores).

    ## Arguments

    | argument | default | meaning |
    |---|---|---|
    | obs_mode | "raw" | "raw" or "intent" |
    | action_mode | "discrete" | "discrete" or "continuous" |
    | image_size | (128, 72) | raw image (W, H); 480 x 270 is the detector's |
    | render_mode | None | "rgb_array": ``render()`` returns the head-camera image |
    | subjects | 1 | synthetic subjects to draw from |
    | objects | "per_label" | catalog names, "per_label" (13) or None (all 54) |
    | sessions | ("cw", "ccw") | protocol sessions |
    | split | "train" | "train", "test" or "all" trials |
    | episode | "trial" | "trial" or "object" (six trials) |
    | seed | 0 | the protocol's seed (subjects, trials, signals); ``reset(seed)`` draws the trials |
    | emg_preset | "default" | synthetic EMG preset (sim.emg.PRESETS) |
    | vision_every | 2 | intent mode: a detector frame every N steps |
    | fusion | "paper_smoothed" | intent mode: the rule behind ``fused`` |
    | grip_wait_s | 0.0 | the person waits up to this long for the grip before lifting |
    | decoder_cache | "out/env_cache" | intent mode: EMG models trained here on first use (training trials only) |
    | detector | None | intent mode: checkpoint (default assets/models/detector.pt) |
    | worlds | None | compiled object scenes (and their renderers) kept per process; None: all of the env's objects, so resets never recompile |
    | action_latency_s | 0.012 | when an action acts after the start of its step |
    | torch_threads | 1 | intent mode: torch threads of the process (the detector); None leaves torch alone |
    | replay | None | a folder of recorded session files (``envs.replay``): their trials, EMG and gaze instead of the generators; subjects, objects and sessions come from them, the arm follows their phase events, decoders train on their training trials |
    | artifacts | None | ``{factor: severity}`` (``envs.artifacts``: electrode shift, fatigue, ..., lighting, occlusion, gaze noise) in every episode's signals and images; intent mode's decoders still train on clean trials. A replay takes only lighting and occlusion |
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1.0 / 0.032}

    def __init__(self, obs_mode: str = "raw", action_mode: str = "discrete", image_size: Sequence[int] = (128, 72),
                 render_mode: Optional[str] = None, subjects: int = 1, objects: Any = "per_label",
                 sessions: Sequence[str] = ("cw", "ccw"), split: str = "train", episode: str = "trial", seed: int = 0,
                 emg_preset: str = "default", vision_every: int = 2, fusion: str = "paper_smoothed",
                 grip_wait_s: float = 0.0, decoder_cache: Optional[str] = "out/env_cache", detector: Optional[str] = None,
                 worlds: Optional[int] = None, action_latency_s: float = 0.012, torch_threads: Optional[int] = 1,
                 replay: Optional[str] = None, artifacts: Optional[Dict[str, float]] = None,
                 success_reward: float = 1.0,
                 preshape_reward: float = 0.01, timing_reward: float = 0.5, command_cost: float = 0.01) -> None:
        from envs.world import WorldCache
        from intent.fusion import RULES
        from sim import protocol
        from sim.catalog import Catalog

        self._kwargs = {k: v for k, v in locals().items() if k not in ("self", "WorldCache", "RULES", "protocol",
                                                                      "Catalog", "__class__")}
        if obs_mode not in ("raw", "intent"):
            raise ValueError(f"obs_mode must be 'raw' or 'intent', got {obs_mode!r}")
        if action_mode not in ("discrete", "continuous"):
            raise ValueError(f"action_mode must be 'discrete' or 'continuous', got {action_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if split not in ("train", "test", "all"):
            raise ValueError(f"split must be 'train', 'test' or 'all', got {split!r}")
        if episode not in ("trial", "object"):
            raise ValueError(f"episode must be 'trial' or 'object', got {episode!r}")
        if fusion not in RULES:
            raise ValueError(f"fusion must be one of {', '.join(RULES)}, got {fusion!r}")
        w, h = (int(image_size[0]), int(image_size[1]))
        if not (8 <= w <= 1920 and 8 <= h <= 1080):
            raise ValueError(f"image_size must be (W, H) within 8..1920 x 8..1080, got {tuple(image_size)}")
        if not 0.0 <= action_latency_s <= 0.032:
            raise ValueError(f"action_latency_s must be in [0, 0.032] s, got {action_latency_s!r}")
        self.obs_mode, self.action_mode, self.render_mode = obs_mode, action_mode, render_mode
        self.image_size = (w, h)
        self.catalog = Catalog()
        self.replay = replay
        self._replay = None
        if replay is not None:
            from envs.replay import ReplaySet

            if grip_wait_s > 0:
                raise ValueError("grip_wait_s: a replayed recording cannot wait for the grip")
            self._replay = ReplaySet(replay)
            objects, sessions, subjects = list(self._replay.objects), self._replay.sessions, len(self._replay.subjects)
            if self._replay.seed is not None:
                seed = self._replay.seed
        if objects == "per_label":
            objects = [next(o.name for o in self.catalog if o.label == lab) for lab in GRASP_LABELS]
        elif objects is None:
            objects = self.catalog.names()
        self.objects = list(objects)
        self.specs = self.catalog.select(self.objects)
        self.sessions = tuple(protocol.check_session(s) for s in sessions)
        self.n_subjects = int(subjects)
        if self.n_subjects < 1:
            raise ValueError(f"subjects must be >= 1, got {subjects}")
        self.split, self.episode, self.protocol_seed = split, episode, int(seed)
        self.emg_preset, self.vision_every, self.fusion = emg_preset, int(vision_every), fusion
        self.grip_wait_s = float(grip_wait_s)
        from envs.artifacts import check_artifacts, check_replayable

        self.artifacts = check_artifacts(artifacts or {}, "artifacts")
        if replay is not None:
            check_replayable(self.artifacts, "artifacts")
        self.decoder_cache, self.detector_path = decoder_cache, detector
        self.torch_threads = torch_threads
        self.action_latency_s = float(action_latency_s)
        self.weights = {"success": float(success_reward), "preshape": float(preshape_reward),
                        "timing": float(timing_reward), "command": float(command_cost)}
        self.worlds = WorldCache(self.catalog, capacity=int(worlds or len(self.specs)), size=(480, 270))
        self._session_times = {(s.session, s.object_index, s.trial): s.t_start
                               for s in protocol.schedule([(o.name, o.label) for o in self.specs], self.sessions)}
        self._keys = self._trial_keys()
        self._subject_emg: Dict[int, Any] = {}
        self._decoders: Optional[Dict[int, Any]] = None
        self._preshape_ms: Optional[Dict[str, float]] = None
        self._stepper = None
        self._build_spaces()

    # --- spaces ------------------------------------------------------------------------------------
    def _build_spaces(self) -> None:
        from sim.emg import EmgSynthConfig

        # the hand's joint ranges (the same in every scene); the world is kept for the first trial
        rng = self.worlds.get(self.specs[0].name).scene.hand.joint_range
        self._joint_lo, self._joint_hi = rng[:, 0].copy(), rng[:, 1].copy()

        self._n_channels = EmgSynthConfig.preset(self.emg_preset).n_channels
        hand = {"hand_positions": spaces.Box(self._joint_lo - 0.2, self._joint_hi + 0.2, (N_MOTORS,), np.float64),
                "hand_latched": spaces.MultiBinary(N_MOTORS),
                "time": spaces.Box(0.0, 8.0, (1,), np.float64)}
        if self.obs_mode == "raw":
            w, h = self.image_size
            obs = {"image": spaces.Box(0, 255, (h, w, 3), np.uint8),
                   "gaze_xy": spaces.Box(-2.0, 3.0, (MAX_GAZE, 2), np.float64),
                   "gaze_confidence": spaces.Box(0.0, 1.0, (MAX_GAZE,), np.float64),
                   "gaze_valid": spaces.MultiBinary(MAX_GAZE),
                   "emg": spaces.Box(-1.0, 1.0, (self._n_channels, EMG_PER_STEP), np.float64), **hand}
        else:
            obs = {"emg_gesture": spaces.Box(0.0, 1.0, (N_CLASSES,), np.float64),
                   "emg_phase": spaces.Box(0.0, 1.0, (len(PHASES),), np.float64),
                   "vision": spaces.Box(0.0, 1.0, (len(GRASP_LABELS),), np.float64),
                   "vision_missing": spaces.MultiBinary(1),
                   "fused": spaces.Box(0.0, 1.0, (len(GRASP_LABELS),), np.float64),
                   "decided": spaces.MultiBinary(1), **hand}
        self.observation_space = spaces.Dict(obs)
        if self.action_mode == "discrete":
            self.action_space = spaces.MultiDiscrete([N_CLASSES, len(COMMANDS)])
        else:
            self.action_space = spaces.Box(-1.0, 1.0, (N_MOTORS,), np.float32)

    # --- protocol ----------------------------------------------------------------------------------
    def _trial_keys(self) -> List[Tuple[int, str, int, int]]:
        from sim import protocol

        out = []
        for s in self.subject_indices:
            for oi, spec in enumerate(self.specs):
                for session in self.sessions:
                    if self._replay is not None:
                        rs = self._replay
                        reps = [(t.repetition, rs.split_of(s, session, t, self.protocol_seed, spec.index) == "test")
                                for t in rs.trials[(s, session)] if t.object == spec.name]
                    else:
                        test = protocol.test_trials(self.protocol_seed, s, session, spec.index)
                        reps = [(t, t in test) for t in range(protocol.TRIALS_PER_OBJECT)]
                    for t, is_test in sorted(reps):
                        if self.split == "all" or is_test == (self.split == "test"):
                            out.append((s, session, oi, t))
        return out

    @property
    def subject_indices(self) -> List[int]:
        return list(self._replay.subjects) if self._replay is not None else list(range(self.n_subjects))

    def _emg_of(self, subject: int):
        from sim.emg import EmgSynthConfig, SubjectEmg
        from sim.protocol import Subject

        if subject not in self._subject_emg:
            from envs.artifacts import emg_config

            self._subject_emg[subject] = SubjectEmg(emg_config(EmgSynthConfig.preset(self.emg_preset), self.artifacts),
                                                    Subject.from_seed(self.protocol_seed, subject), self.protocol_seed,
                                                    n_objects=len(self.specs))
        return self._subject_emg[subject]

    def _run_config(self):
        return decoder_run_config(self.decoder_cache, self.n_subjects, self.objects, self.sessions, self.protocol_seed,
                                  self.emg_preset, self.vision_every, self.detector_path, self.replay)

    def _decoders_for(self, subject: int):
        """The subject's IntentDecoder (models trained on training trials on first use, cached)."""
        if self._decoders is None:
            from envs import protocol_run as pr
            from intent.vision.detector import Detector

            if self.torch_threads:
                import torch

                # one env per core: torch's default thread pool per process oversubscribes the
                # CPUs when several envs run side by side (40x slower detection measured)
                torch.set_num_threads(int(self.torch_threads))
            cfg = self._run_config()
            paths, info = pr.prepare_decoders(cfg, {})
            params = {}
            if self.fusion in ("reliability", "bayes_filter"):
                params = pr.calibrate(cfg, info, paths, {})
            self._decoders = {"paths": paths, "params": params, "models": {},
                              "detector": Detector.load(cfg.detector)}
        d = self._decoders
        if subject not in d["models"]:
            from envs.policy import IntentDecoder
            from intent.emg.classifier import load_model
            from intent.fusion import rules_from_config

            model = load_model(d["paths"][subject])
            rel = (d["params"].get(subject) or {}).get("reliability")
            rules = rules_from_config([self.fusion], rel)
            d["models"] = {subject: IntentDecoder(model, d["detector"], rules, selection="paper")}
        return d["models"][subject]

    def _preshape_times(self) -> Dict[str, float]:
        if self._preshape_ms is None:
            from sim.grasp_check import preshape_times
            from sim.scene import Scene

            self._preshape_ms = preshape_times(Scene([self.specs[0]]))
        return self._preshape_ms

    # --- episode -----------------------------------------------------------------------------------
    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - {"subject", "object", "session", "trial"}
        if unknown:
            raise ValueError(f"reset options: unknown keys {sorted(unknown)}; use subject, object, session, trial")
        keys = self._keys
        if "object" in opts:
            if opts["object"] not in self.objects:
                raise ValueError(f"reset options: object {opts['object']!r} is not among this env's objects {self.objects}")
            oi = self.objects.index(opts["object"])
            keys = [k for k in keys if k[2] == oi]
        for name, pos in (("subject", 0), ("session", 1), ("trial", 3)):
            if name in opts and not (name == "trial" and self.episode == "object"):
                keys = [k for k in keys if k[pos] == opts[name]]
        if not keys:
            raise ValueError(f"reset options {opts}: no trial of split {self.split!r} matches")
        key = keys[int(self.np_random.integers(len(keys)))]
        if self.episode == "object":
            self._queue = [(key[0], key[1], key[2], t) for t in range(6)]
        else:
            self._queue = [key]
        self._start_trial(self._queue.pop(0))
        return self._observation(None), self._info(trial_start=True)

    def _start_trial(self, key: Tuple[int, str, int, int]) -> None:
        from envs.policy import TrialTruth
        from sim.protocol import Subject
        from sim.trial import TrialStepper, setup_trial

        s, session, oi, trial = key
        spec = self.specs[oi]
        self._key = key
        self._world = self.worlds.get(spec.name)
        scene = self._world.scene
        person = Subject.from_seed(self.protocol_seed, s)
        world = self._world
        gaze = world.use_artifacts(self.artifacts)
        frame = (lambda: world.render((480, 270))) if self.obs_mode == "intent" else None  # the detector's size
        if self._replay is not None:
            from envs.replay import ReplaySensors, replay_setup

            rec, tr = self._recorded(s, session, spec.name, trial)
            self._stepper = TrialStepper(scene, replay_setup(scene.preshapes, spec, rec, tr, person,
                                                             self.protocol_seed)).start()
            self._sensors = ReplaySensors(self._stepper, rec, tr, frame, self.vision_every)
        else:
            setup = setup_trial(scene.preshapes, spec, session, trial, person, self.protocol_seed)
            self._stepper = TrialStepper(scene, setup, grip_wait_s=self.grip_wait_s).start()
            self._sensors = TrialSensors(self._stepper, self._emg_of(s), gaze, frame, self.vision_every,
                                         self._session_times[(session, oi, trial)])
        self._truth = TrialTruth(spec.label, self._stepper.motion)
        self._c = 0
        self._closed_scored = False
        self._prev_targets: Optional[np.ndarray] = None
        self._intent_obs = None
        if self.obs_mode == "intent":
            self._intent = self._decoders_for(s)
            self._intent.reset()

    def _recorded(self, subject: int, session: str, obj: str, repetition: int):
        """(the recorded session, its trial) of a replayed trial; one session file in memory."""
        from intent.sessions import read_session

        key = (subject, session)
        if getattr(self, "_recorded_key", None) != key:
            self._recorded_session = read_session(self._replay.paths[key])
            self._recorded_key = key
        return self._recorded_session, self._replay.trial(subject, session, obj, repetition)

    def _observation(self, obs: Optional[StepObservation]) -> Dict[str, np.ndarray]:
        st = self._stepper
        hand = {"hand_positions": np.clip(st.hand.positions(st.scene.data), self._joint_lo - 0.2, self._joint_hi + 0.2),
                "hand_latched": st.hand.latched.astype(np.int8),
                "time": np.array([min(st.time, 8.0)], np.float64)}
        if self.obs_mode == "raw":
            gxy = np.zeros((MAX_GAZE, 2))
            gc = np.zeros(MAX_GAZE)
            gv = np.zeros(MAX_GAZE, np.int8)
            emg = np.zeros((self._n_channels, EMG_PER_STEP))
            if obs is not None:
                n = min(len(obs.gaze_t), MAX_GAZE)
                gxy[:n] = np.clip(obs.gaze_xy[-n:] if n else gxy[:0], -2.0, 3.0)
                gc[:n] = obs.gaze_confidence[-n:] if n else gc[:0]
                gv[:n] = 1
                e = obs.emg.T
                emg[:, : e.shape[1]] = np.clip(e[:, :EMG_PER_STEP], -1.0, 1.0)
            return {"image": self._world.render(self.image_size), "gaze_xy": gxy, "gaze_confidence": gc,
                    "gaze_valid": gv, "emg": emg, **hand}
        it = self._intent_obs
        if it is None:
            base = {"emg_gesture": np.zeros(N_CLASSES), "emg_phase": np.zeros(len(PHASES)),
                    "vision": np.full(13, 1 / 13), "vision_missing": np.ones(1, np.int8),
                    "fused": np.full(13, 1 / 13), "decided": np.zeros(1, np.int8)}
        else:
            from envs.policy import Intent

            base = {"emg_gesture": np.clip(it.gesture, 0, 1), "emg_phase": np.clip(it.phase, 0, 1),
                    "vision": np.clip(Intent.probs(it.vision), 0, 1),
                    "vision_missing": np.array([int(Intent.missing(it.vision))], np.int8),
                    "fused": np.clip(it.fused[self.fusion], 0, 1), "decided": np.ones(1, np.int8)}
        return {**base, **hand}

    def _info(self, trial_start: bool = False) -> Dict[str, Any]:
        st = self._stepper
        k = min(max(st.k - 1, 0), st.motion.n - 1)
        s, session, oi, trial = self._key
        return {"phase": PHASES[int(st.motion.phase[k])], "true_label": int(self.specs[oi].label),
                "contact": st.hand_contact_now(),
                "trial": {"subject": s, "session": session, "object_index": oi, "object_name": self.specs[oi].name,
                          "trial": trial},
                "trial_start": bool(trial_start), "reward_terms": {k_: 0.0 for k_ in self.weights}}

    def _schedule(self, action) -> float:
        """Turn the action into hand commands; returns the command-cost term."""
        st = self._stepper
        k_act = st.k + int(round(self.action_latency_s / st.dt))
        if self.action_mode == "discrete":
            a = np.asarray(action).reshape(-1)
            if a.shape != (2,) or not self.action_space.contains(a.astype(np.int64)):
                raise ValueError(f"action {action!r} is not in {self.action_space}")
            label, cmd = int(a[0]), int(a[1])
            cmds = []
            if label:
                cmds.append((k_act, "preshape", label))
            if cmd:
                cmds.append((k_act, COMMANDS[cmd], 0))
            st.schedule(cmds)
            return float(len(cmds))
        a = np.clip(np.asarray(action, float).reshape(-1), -1.0, 1.0)
        if a.shape != (N_MOTORS,):
            raise ValueError(f"action must have {N_MOTORS} entries in [-1, 1], got shape {a.shape}")
        st.set_targets(self._joint_lo + (a + 1.0) / 2.0 * (self._joint_hi - self._joint_lo), step=k_act)
        change = 0.0 if self._prev_targets is None else float(np.mean(np.abs(a - self._prev_targets)))
        self._prev_targets = a
        return change

    def step(self, action):
        if self._stepper is None or self._stepper.finished:
            raise RuntimeError("call reset() before step() (the episode is over)")
        st = self._stepper
        terms = {k: 0.0 for k in self.weights}
        terms["command"] = -self.weights["command"] * self._schedule(action)
        st.step()
        obs = self._sensors.observe(self._c)
        self._c += 1
        if self.obs_mode == "intent":
            it = self._intent.step(obs)
            if it is not None:
                self._intent_obs = it
        ev = st.motion.events
        t = st.time
        label = self._truth.label
        if ev["reach_onset"] <= t < ev["grasp_onset"] and st.preshaped_label == label:
            terms["preshape"] = self.weights["preshape"]
        close = next((a for a in st.applied if a[1] == "close"), None)
        if close is not None and not self._closed_scored:
            self._closed_scored = True
            off_ms = 1000.0 * (close[0] * st.dt - ev["grasp_onset"])
            terms["timing"] = self.weights["timing"] * float(np.interp(off_ms, CLOSE_TOLERANCE_MS, CLOSE_TOLERANCE))
        observation = self._observation(obs)
        info = self._info()
        terminated = False
        if st.done:
            info.update(self._finish_trial(terms))
            if self._queue:
                self._start_trial(self._queue.pop(0))
                observation = self._observation(None)
                info["next_trial"] = self._info(trial_start=True)["trial"]
            else:
                terminated = True
        info["reward_terms"] = terms
        return observation, float(sum(terms.values())), terminated, False, info

    def _finish_trial(self, terms: Dict[str, float]) -> Dict[str, Any]:
        from types import SimpleNamespace

        from envs.closed_loop import trial_metrics

        st = self._stepper
        outcome, _ = st.finish()
        o = outcome.as_dict()
        applied = [{"t": k * st.dt, "cmd": cmd, "label": int(lab)} for k, cmd, lab in st.applied]
        events = {k: float(v) for k, v in st.motion.events.items()}
        m = trial_metrics(SimpleNamespace(outcome=o, events=events, applied=applied), self._preshape_times())
        terms["success"] = self.weights["success"] * float(outcome.success)
        s, session, oi, trial = self._key
        return {"success": bool(outcome.success), "failure_reason": None if outcome.success else outcome.reason,
                "margin_ms": m["margin_ms"], "close_offset_ms": m["close_offset_ms"], "outcome": o,
                "trial_result": {"trial": {"subject": s, "session": session, "object_index": oi,
                                           "object_name": self.specs[oi].name, "trial": trial},
                                 "outcome": o, "events": events, "applied": applied}}

    # --- rendering and lifetime ----------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._stepper is None:
            raise RuntimeError("call reset() before render()")
        return self._world.render(self.image_size)

    def open_renderers(self) -> int:
        """GL contexts this env holds (at most ``worlds``)."""
        return self.worlds.open_renderers

    def close(self) -> None:
        self.worlds.close()
        self._stepper = None

    def __getstate__(self):
        """Pickles as its constructor arguments and random state; an unpickled env is reset()."""
        return {"kwargs": self._kwargs, "rng": self.np_random.bit_generator.state if self._np_random is not None else None}

    def __setstate__(self, state) -> None:
        self.__init__(**state["kwargs"])
        if state["rng"] is not None:
            self._np_random = np.random.Generator(np.random.PCG64())
            self._np_random.bit_generator.state = state["rng"]


class ScriptedDecoderAgent:
    """The closed-loop issue's decoder policy (``envs.policy.DecoderPolicy``) as an agent of a
    ``raw`` environment with ``image_size=(480, 270)`` and discrete actions: it rebuilds the
    rig's observation from the env's, uses a frame every ``vision_every`` steps as the protocol
    run does, and turns each decision's command into an action (acting 12 ms after the step
    starts, as the decoder policy's commands do)."""

    def __init__(self, policy, vision_every: int = 2) -> None:
        self.policy = policy
        self.vision_every = int(vision_every)

    def reset(self) -> None:
        self.policy.reset()
        self._c = 0

    def act(self, observation: Dict[str, np.ndarray]) -> np.ndarray:
        t1 = float(observation["time"][0])
        if t1 <= 0.0:  # the reset observation: no samples yet
            return np.zeros(2, np.int64)
        c = self._c
        self._c += 1
        n = int(observation["gaze_valid"].sum())
        frame = observation["image"] if c % self.vision_every == 0 else None
        obs = StepObservation(c, t1 - 0.032, t1, observation["emg"].T.copy(), 1562.5, np.zeros(n),
                              observation["gaze_xy"][:n], observation["gaze_confidence"][:n], frame,
                              t1 if frame is not None else None, observation["hand_positions"],
                              observation["hand_latched"].astype(bool))
        action = np.zeros(2, np.int64)
        for cmd in self.policy.act(obs):
            if cmd.cmd == "preshape":
                action[0] = cmd.label
            else:
                action[1] = COMMANDS.index(cmd.cmd)
        return action
