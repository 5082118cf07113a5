"""The stepwise physical trial (sim.trial.TrialStepper): it reproduces run_trial and the outcomes
of the scripted grasp check from before it existed, commands act at their physics step, the
person's optional wait for the grip, and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from sim.catalog import Catalog
from sim.protocol import Subject
from sim.scene import Scene
from sim.trial import STEPS_PER_CONTROL, TrialStepper, oracle_commands, run_trial, setup_trial

CAT = Catalog()
SUBJECT = Subject.from_seed(0, 0)


def _setup(name, session, trial):
    spec = CAT[name]
    scene = Scene([spec])
    return scene, spec, setup_trial(scene.preshapes, spec, session, trial, SUBJECT, 0)


def _stepwise(scene, setup, commands):
    """Drive the stepper one control step at a time, handing each step its own commands."""
    st = TrialStepper(scene, setup, record=True).start()
    pending = sorted(commands)
    while not st.done:
        k0 = st.k
        due = [c for c in pending if c[0] < k0 + STEPS_PER_CONTROL]
        pending = [c for c in pending if c[0] >= k0 + STEPS_PER_CONTROL]
        st.step(due)
    return st, st.finish()


@pytest.mark.parametrize("name,session,trial,offset", [("water_bottle", "cw", 1, 0), ("marker", "ccw", 4, 3)])
def test_stepper_reproduces_run_trial(name, session, trial, offset):
    scene, spec, setup = _setup(name, session, trial)
    label = (spec.label - 1 + offset) % 13 + 1
    cmds = oracle_commands(setup.motion, label)
    ref, rec = run_trial(scene, setup, cmds, record=True)
    st, (out, rec2) = _stepwise(scene, setup, cmds)
    np.testing.assert_array_equal(rec.obj_pos, rec2.obj_pos)
    np.testing.assert_array_equal(rec.ctrl, rec2.ctrl)
    assert out.as_dict() == ref.as_dict()
    assert [c[0] for c in st.applied] == [c[0] for c in cmds]  # every command at its own physics step
    assert st.n_control_steps == 125 and st.k == 2000


# Outcomes of run_trial before the stepper existed (main at 949bb1c): the grasp check's numbers
# stand on these code paths.
BEFORE = [
    ("die", "ccw", 4, 0, True, "ok", 0.072536),
    ("marker", "ccw", 4, 3, False, "release_disturbed", 0.073725),
    ("tennis_ball", "cw", 1, 5, False, "knocked", 0.004640),
]


@pytest.mark.parametrize("name,session,trial,offset,success,reason,lift", BEFORE)
def test_outcomes_as_before_the_stepper(name, session, trial, offset, success, reason, lift):
    scene, spec, setup = _setup(name, session, trial)
    label = (spec.label - 1 + offset) % 13 + 1
    out, _ = run_trial(scene, setup, oracle_commands(setup.motion, label))
    assert (out.success, out.reason) == (success, reason)
    assert out.lift == pytest.approx(lift, abs=1e-4)


def test_commands_act_at_their_step_and_late_ones_at_once():
    scene, spec, setup = _setup("die", "cw", 0)
    st = TrialStepper(scene, setup).start()
    st.step([(5, "preshape", 3)])
    assert st.applied == [(5, "preshape", 3)] and st.k == STEPS_PER_CONTROL
    st.step([(2, "preshape", 4), (40, "preshape", 5)])  # 2 is past: acts at the first step now
    assert st.applied[1] == (16, "preshape", 4)
    st.step()
    assert st.applied[2] == (40, "preshape", 5)
    assert scene.hand.label == 5
    with pytest.raises(ValueError, match="unknown hand command"):
        st.step([(60, "squeeze", 1)])


def test_stepper_errors():
    scene, spec, setup = _setup("die", "cw", 0)
    st = TrialStepper(scene, setup)
    with pytest.raises(RuntimeError, match="before start"):
        st.step()
    st.start()
    with pytest.raises(RuntimeError, match="step the trial to its end"):
        st.finish()
    st.run()
    st.finish()
    with pytest.raises(RuntimeError, match="already"):
        st.finish()
    with pytest.raises(RuntimeError, match="over"):
        st.step()
    with pytest.raises(ValueError, match="grip_wait_s"):
        TrialStepper(scene, setup, grip_wait_s=-1.0)


def _late_close(scene, spec, setup, wait):
    """Close 20 ms before the lift; open and relax on the live plan's onsets."""
    mo = setup.motion
    st = TrialStepper(scene, setup, grip_wait_s=wait).start()
    st.schedule([(mo.step_of("reach_onset"), "preshape", spec.label), (mo.step_of("lift_onset") - 10, "close", spec.label)])
    sent = set()
    while not st.done:
        for event, cmd in (("release_onset", "open"), ("rest_onset", "relax")):
            k = st.motion.step_of(event)
            if event not in sent and k < st.k + STEPS_PER_CONTROL:
                st.schedule([(k, cmd, 0)])
                sent.add(event)
        st.step()
    return st, st.finish()[0]


def test_a_late_close_fails_unless_the_person_waits_for_the_grip():
    scene, spec, setup = _setup("tennis_ball", "cw", 0)
    st0, out0 = _late_close(scene, spec, setup, 0.0)
    assert (out0.success, out0.reason) == (False, "not_lifted") and st0.delay_steps == 0
    st1, out1 = _late_close(scene, spec, setup, 0.5)
    assert out1.success, out1.reason
    # the person held still until the grip settled (latched), well within the 0.5 s allowed
    assert 10 < st1.delay_steps < 250
    assert out1.details["grip_wait_ms"] == pytest.approx(2.0 * st1.delay_steps)
    lift0, lift1 = setup.motion.events["lift_onset"], st1.motion.events["lift_onset"]
    assert lift1 - lift0 == pytest.approx(st1.delay_steps * 0.002)
    assert st1.n_steps == 2000 + st1.delay_steps
    assert st1.motion.events["reach_onset"] == setup.motion.events["reach_onset"]


def test_motion_delay_repeats_the_row_and_moves_later_events():
    _, _, setup = _setup("die", "cw", 0)
    mo = setup.motion.copy()
    k = mo.step_of("lift_onset")
    before = mo.socket_pos.copy()
    mo.delay(k, 5)
    assert mo.n == 2005 and len(mo.phase) == 2005 and len(mo.place_weight) == 2005
    np.testing.assert_array_equal(mo.socket_pos[k:k + 5], np.repeat(before[k - 1:k], 5, axis=0))
    np.testing.assert_array_equal(mo.socket_pos[k + 5:], before[k:])
    assert mo.step_of("lift_onset") == k + 5
    assert mo.events["grasp_onset"] == setup.motion.events["grasp_onset"]
    # the setup's own plan is untouched
    assert setup.motion.n == 2000
    with pytest.raises(ValueError, match="delay"):
        mo.delay(0, 1)
