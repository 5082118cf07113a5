"""The prosthesis controller (envs/controller.py): phase order, debouncing, timing gates, the
close deadline and the label hysteresis, on hand-made decoder outputs."""

from __future__ import annotations

import numpy as np
import pytest

from envs.controller import ControllerConfig, ProstheticController

DT = 0.032
REST, REACH, GRASP, RETURN = (np.eye(4)[i] for i in range(4))


def fused_for(label, p=0.9):
    f = np.full(13, (1 - p) / 12)
    f[label - 1] = p
    return f


def run(ctl, seq, t0=0.0):
    """Feed (phase probabilities, fused) pairs one decision apart; return [(t, commands)]."""
    out = []
    for i, (ph, fu) in enumerate(seq):
        t = t0 + i * DT
        cmds = ctl.update(t, ph, fu)
        if cmds:
            out.append((round(t, 3), cmds))
    return out


def test_full_cycle_in_phase_order():
    cfg = ControllerConfig()
    ctl = ProstheticController(cfg)
    f = fused_for(5)
    seq = [(REST, f)] * 5 + [(REACH, f)] * 40 + [(GRASP, f)] * 40 + [(RETURN, f)] * 10 + [(REST, f)] * 10
    events = run(ctl, seq)
    cmds = [c for _, cs in events for c in cs]
    assert [c[0] for c in cmds] == ["preshape", "close", "open", "relax"]
    assert cmds[0] == ("preshape", 5) and cmds[1] == ("close", 5)
    t = {c[0]: tt for tt, cs in events for c in cs}
    # preshape after reach_windows reach decisions
    assert t["preshape"] == pytest.approx((5 + cfg.reach_windows - 1) * DT)
    # the grasp phase starts at decision 45, but the close waits for grasp_after_s since the
    # reach was detected and for grasp_windows smoothed decisions
    assert t["close"] >= t["preshape"] + cfg.grasp_after_s - 1e-9
    assert ctl.state == "rest" and ctl.label == 0


def test_close_never_before_the_gate_and_at_the_latest_at_the_deadline():
    cfg = ControllerConfig(grasp_after_s=0.5, grasp_deadline_s=0.8)
    ctl = ProstheticController(cfg)
    f = fused_for(2)
    # the decoder says grasp right after reach: still no close before 0.5 s
    events = run(ctl, [(REACH, f)] * 2 + [(GRASP, f)] * 40)
    t_pre = events[0][0]
    t_close = next(t for t, cs in events if ("close", 2) in cs)
    assert t_close - t_pre >= 0.5 - 1e-9
    assert t_close - t_pre <= 0.5 + 6 * DT  # smoothing and debouncing are already satisfied
    # the decoder never says grasp: the deadline closes
    ctl = ProstheticController(cfg)
    events = run(ctl, [(REACH, f)] * 60)
    t_pre = events[0][0]
    t_close = next(t for t, cs in events if ("close", 2) in cs)
    assert 0.8 - 1e-9 <= t_close - t_pre < 0.8 + DT


def test_debounce_resets_on_a_failed_decision():
    cfg = ControllerConfig(reach_windows=3)
    ctl = ProstheticController(cfg)
    f = fused_for(1)
    assert run(ctl, [(REACH, f), (REACH, f), (REST, f), (REACH, f), (REACH, f)]) == []
    assert run(ctl, [(REACH, f)], t0=1.0) == [(1.0, [("preshape", 1)])]


def test_return_only_after_grasp_and_its_gate():
    ctl = ProstheticController(ControllerConfig(return_after_s=0.3))
    f = fused_for(3)
    # return evidence in reach is ignored (no open without a close)
    events = run(ctl, [(REACH, f)] * 3 + [(RETURN, f)] * 5)
    assert [c for _, cs in events for c in cs] == [("preshape", 3)]
    ctl = ProstheticController(ControllerConfig(return_after_s=0.3, grasp_after_s=0.0, grasp_windows=1,
                                                grasp_smoothing=0.0))
    events = run(ctl, [(REACH, f)] * 2 + [(GRASP, f)] + [(RETURN, f)] * 20)
    t = {c[0]: tt for tt, cs in events for c in cs}
    assert t["open"] - t["close"] >= 0.3 - 1e-9


def test_label_hysteresis():
    cfg = ControllerConfig(label_margin=0.2, label_windows=2, grasp_deadline_s=10.0, grasp_after_s=10.0)
    ctl = ProstheticController(cfg)
    a, close_b, far_b = fused_for(4, 0.5), np.full(13, 0.0), np.full(13, 0.0)
    close_b[[3, 6]] = [0.45, 0.55]  # label 7 leads label 4 by 0.1 < margin
    far_b[[3, 6]] = [0.2, 0.8]  # label 7 leads by 0.6
    events = run(ctl, [(REACH, a)] * 2 + [(REACH, close_b)] * 5)
    assert [c for _, cs in events for c in cs] == [("preshape", 4)]
    events = run(ctl, [(REACH, far_b)], t0=1.0)
    assert events == []  # one decision is not enough
    events = run(ctl, [(REACH, far_b)], t0=1.1)
    assert events == [(1.1, [("preshape", 7)])] and ctl.label == 7


def test_labels_are_ignored_once_closed():
    ctl = ProstheticController(ControllerConfig(grasp_after_s=0.0, grasp_windows=1, grasp_smoothing=0.0))
    events = run(ctl, [(REACH, fused_for(9))] * 2 + [(GRASP, fused_for(9))] + [(GRASP, fused_for(1))] * 10)
    assert [c for _, cs in events for c in cs] == [("preshape", 9), ("close", 9)]


def test_config_validation():
    with pytest.raises(ValueError, match="grasp_threshold"):
        ControllerConfig(grasp_threshold=0.0)
    with pytest.raises(ValueError, match="reach_windows"):
        ControllerConfig(reach_windows=0)
    with pytest.raises(ValueError, match="grasp_deadline_s"):
        ControllerConfig(grasp_after_s=1.0, grasp_deadline_s=0.5)
    with pytest.raises(ValueError, match="grasp_smoothing"):
        ControllerConfig(grasp_smoothing=1.0)
    with pytest.raises(ValueError, match="entries"):
        ProstheticController().update(0.0, np.ones(3) / 3, fused_for(1))
