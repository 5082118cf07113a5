"""One protocol trial in the closed loop: the stepwise physical trial, the person's sensors and a
policy, joined with the latency model; and what a trial's result says about the prosthesis
(success, close timing, the actuation-time margin).

Per 32 ms control step ``c`` (times from the trial's cue)::

    stepper.step()          physics to the end of the step, applying commands due in it
    sensors.observe(c)      the EMG and gaze samples of the step, a frame at the vision rate
    policy.act(obs)         decisions -> commands, each with the time it acts
    stepper.schedule(...)   at the physics step of that time (never in the past)

so a command decided from the data of step ``c`` acts in step ``c + 1`` or later.

Actuation-time margin (DESIGN.md section 8): true grasp onset minus (the time the commanded
preshape became final and correct + the time the hand needs to reach that preshape from open,
``preshape_time_ms``).  "Final" is the preshape the hand closed from; it became final when the
last preshape command before the close acted.  Negative: the hand was still moving when the
object was reached.  Undefined (None) when the hand closed from a wrong preshape or never
closed; both are counted.  ``close_offset_ms`` is the close's acting time minus the true grasp
onset: a close more than 50 ms early tends to knock the object (the fingers close before it is
between them), one after the lift onset finds it gone (the close-timing study in the README).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

import numpy as np

from envs.policy import TimedCommand, TrialTruth
from envs.sensors import TrialSensors
from intent.taxonomy import GRASP_NAMES, PHASE_COLUMNS, PHASES
from sim.trial import TrialStepper

EARLY_CLOSE_MS = 50.0  # a close this much before grasp onset counts as early


@dataclass
class ClosedLoopResult:
    """Everything one closed-loop trial produced (JSON-able summary + per-step arrays)."""

    outcome: Dict[str, Any]
    commands: List[Dict[str, Any]]  # as decided: t (acts), decided_t, cmd, label
    applied: List[Dict[str, Any]]  # as they acted in the physics: t, cmd, label
    events: Dict[str, float]  # the person's plan as carried out (s from the cue)
    log: Dict[str, np.ndarray]  # per control step (see envs.policy.StepLog)
    truth_phase: np.ndarray  # per logged decision: the true phase id at its time (evaluation only)
    truth_column: np.ndarray  # per logged decision: index into PHASE_COLUMNS
    wall: Dict[str, float] = field(default_factory=dict)  # seconds per stage
    step_latency_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))


def run_closed_loop(stepper: TrialStepper, sensors: TrialSensors, policy, truth: Optional[TrialTruth] = None,
                    frame_sink=None) -> ClosedLoopResult:
    """Run one trial to its end with ``policy`` (reset here); ``truth`` goes only to policies
    that declare ``needs_truth``.  ``frame_sink(obs, policy)`` is called after every step (e.g.
    to record an example video)."""
    if getattr(policy, "needs_truth", False):
        if truth is None:
            raise ValueError(f"policy {policy.name!r} needs the trial's truth")
        policy.reset(truth)
    else:
        policy.reset()
    dt = stepper.dt
    wall = {"physics": 0.0, "sensors": 0.0, "policy": 0.0}
    lat: List[float] = []
    commands: List[TimedCommand] = []
    c = 0
    if not stepper.started:
        stepper.start()
    while not stepper.done:
        t0 = time.perf_counter()
        stepper.step()
        t1 = time.perf_counter()
        obs = sensors.observe(c)
        t2 = time.perf_counter()
        cmds = policy.act(obs, truth) if getattr(policy, "needs_truth", False) else policy.act(obs)
        t3 = time.perf_counter()
        wall["physics"] += t1 - t0
        wall["sensors"] += t2 - t1
        wall["policy"] += t3 - t2
        lat.append(1000.0 * (t3 - t2))
        for cmd in cmds:
            k = max(stepper.k, int(round(cmd.t / dt)))
            stepper.schedule([(k, cmd.cmd, cmd.label)])
            commands.append(cmd)
        if frame_sink is not None:
            frame_sink(obs, policy, cmds)
        c += 1
    outcome, _ = stepper.finish()
    log = policy.log.arrays()
    mo = stepper.motion
    t = log.get("t", np.zeros(0))
    idx = np.clip(np.round(np.asarray(t, float) / dt).astype(int) - 1, 0, mo.n - 1) if len(t) else np.zeros(0, int)
    phase = np.asarray(mo.phase)[idx] if len(t) else np.zeros(0, int)
    column = phase.astype(int).copy()
    column[(phase == PHASES.index("rest")) & (np.asarray(t) >= mo.events["reach_onset"])] = PHASE_COLUMNS.index("rest_post")
    return ClosedLoopResult(
        outcome=outcome.as_dict(),
        commands=[{"t": c_.t, "decided_t": c_.decided_t, "cmd": c_.cmd, "label": c_.label} for c_ in commands],
        applied=[{"t": k * dt, "cmd": cmd, "label": int(lab)} for k, cmd, lab in stepper.applied],
        events={k: float(v) for k, v in mo.events.items()},
        log=log, truth_phase=phase.astype(np.int8), truth_column=column.astype(np.int8), wall=wall,
        step_latency_ms=np.asarray(lat),
    )


def trial_metrics(result: ClosedLoopResult, preshape_time_ms: Dict[str, float]) -> Dict[str, Any]:
    """Close timing, final preshape and actuation-time margin of one trial (module doc)."""
    out = result.outcome
    ev = result.events
    true_label = int(out["true_label"])
    applied = result.applied
    close_i = next((i for i, a in enumerate(applied) if a["cmd"] == "close"), None)
    preshapes = [a for a in (applied[:close_i] if close_i is not None else applied) if a["cmd"] == "preshape"]
    grasp_onset = ev["grasp_onset"]
    m: Dict[str, Any] = {"closed": close_i is not None, "n_preshapes": len(preshapes),
                         "final_label": None, "final_correct": False, "final_time_s": None,
                         "final_phase": None, "margin_ms": None, "close_offset_ms": None,
                         "early_close": False, "late_close": False, "margin_undefined": None}
    if close_i is None:
        m["late_close"] = True
        m["margin_undefined"] = "no_close"
        return m
    t_close = applied[close_i]["t"]
    m["close_offset_ms"] = 1000.0 * (t_close - grasp_onset)
    m["early_close"] = m["close_offset_ms"] < -EARLY_CLOSE_MS
    m["late_close"] = t_close >= ev["lift_onset"]
    if not preshapes:
        m["margin_undefined"] = "no_preshape"
        return m
    final = preshapes[-1]
    # the preshape became final when the last command that changed the label acted
    first_of_final = len(preshapes) - 1
    while first_of_final > 0 and preshapes[first_of_final - 1]["label"] == final["label"]:
        first_of_final -= 1
    t_final = preshapes[first_of_final]["t"]
    m["final_label"] = int(final["label"])
    m["final_correct"] = int(final["label"]) == true_label
    m["final_time_s"] = float(t_final)
    m["final_phase"] = _phase_at(ev, t_final)
    if not m["final_correct"]:
        m["margin_undefined"] = "wrong_preshape"
        return m
    need = preshape_time_ms[GRASP_NAMES[true_label]] / 1000.0
    m["margin_ms"] = 1000.0 * (grasp_onset - (t_final + need))
    return m


def _phase_at(events: Dict[str, float], t: float) -> str:
    """True phase column at time ``t`` from the plan's events."""
    if t < events["reach_onset"]:
        return "rest_pre"
    if t < events["grasp_onset"]:
        return "reach"
    if t < events["release_onset"]:
        return "grasp"
    if t < events["rest_onset"]:
        return "return"
    return "rest_post"
