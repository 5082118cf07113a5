"""Fusion rules (intent/fusion.py) against hand-computed products, missing modalities, smoothing,
the filter, reliability fitting and calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from intent import fusion as fu
from intent.fusion import Evidence


def emg14(rest=0.0, **labels):
    g = np.zeros(14)
    g[0] = rest
    for k, v in labels.items():
        g[int(k[1:])] = v
    return g


def vis13(**labels):
    v = np.zeros(13)
    for k, p in labels.items():
        v[int(k[1:]) - 1] = p
    return v


def test_emg_label_probs_exclude_and_spread_by_hand():
    g = emg14(rest=0.5, l1=0.3, l4=0.2)
    ex = fu.emg_label_probs(g, "exclude")
    np.testing.assert_allclose(ex[[0, 3]], [0.6, 0.4])
    assert ex.sum() == pytest.approx(1.0) and np.count_nonzero(ex) == 2
    sp = fu.emg_label_probs(g, "spread")
    np.testing.assert_allclose(sp[0], 0.3 + 0.5 / 13)
    np.testing.assert_allclose(sp[1], 0.5 / 13)
    assert sp.sum() == pytest.approx(1.0)
    # a forest that put everything on rest says nothing about the label
    np.testing.assert_allclose(fu.emg_label_probs(emg14(rest=1.0)), np.full(13, 1 / 13))
    with pytest.raises(ValueError, match="rest must be"):
        fu.emg_label_probs(g, "drop")
    with pytest.raises(ValueError, match="expected 14"):
        fu.emg_label_probs(np.ones(13))
    with pytest.raises(ValueError, match="finite"):
        fu.emg_label_probs(np.r_[np.full(13, 0.1), np.nan])


def test_paper_rule_is_the_normalised_product():
    g = emg14(rest=0.2, l1=0.4, l2=0.3, l3=0.1)
    v = vis13(l1=0.1, l2=0.6, l3=0.3)
    out = fu.PaperRule()(g, v)
    m = np.array([0.4, 0.3, 0.1]) / 0.8
    want = m * np.array([0.1, 0.6, 0.3])
    np.testing.assert_allclose(out[:3], want / want.sum(), rtol=1e-9)
    assert out[3:].max() < 1e-9
    assert int(np.argmax(out)) + 1 == 2  # vision flips EMG's argmax (1) to 2


def test_missing_vision_is_emg_alone_not_a_product_with_noise():
    g = emg14(rest=0.1, l5=0.6, l6=0.3)
    confident_wrong = vis13(l9=1.0)
    out = fu.PaperRule()(g, confident_wrong, vision_missing=True)
    np.testing.assert_allclose(out, fu.emg_label_probs(g), rtol=1e-12)


def test_product_with_zeros_stays_finite_and_normalised():
    out = fu.product(vis13(l1=1.0), vis13(l2=1.0))  # disjoint supports
    assert np.all(np.isfinite(out)) and out.sum() == pytest.approx(1.0)


def test_smoothed_rule_is_the_window_mean_of_the_paper_rule():
    rule = fu.SmoothedRule(fu.PaperRule(), window=3)
    base = fu.PaperRule()
    rng = np.random.default_rng(0)
    outs = []
    for i in range(6):
        g = rng.dirichlet(np.ones(14))
        v = rng.dirichlet(np.ones(13))
        outs.append(base(g, v))
        got = rule(g, v)
        want = np.mean(outs[-3:], axis=0)
        np.testing.assert_allclose(got, want / want.sum(), rtol=1e-9)
    rule.reset()
    np.testing.assert_allclose(rule(g, v), base(g, v), rtol=1e-9)
    with pytest.raises(ValueError, match="window"):
        fu.SmoothedRule(window=0)


def test_missing_aware_holds_vision_then_falls_back_to_emg():
    rule = fu.MissingAwareRule(hold_s=0.5, rest_threshold=0.5)
    g = emg14(rest=0.1, l1=0.5, l2=0.4)
    v = vis13(l2=0.9, l3=0.1)
    first = rule.update(Evidence(g, v, False, 0.0))
    np.testing.assert_allclose(first, fu.product(fu.emg_label_probs(g), v))
    # a blink 0.3 s later: the last valid evidence is still used
    held = rule.update(Evidence(g, fu.UNIFORM.copy(), True, 0.3))
    np.testing.assert_allclose(held, first)
    # 0.6 s after the last valid frame: EMG alone
    late = rule.update(Evidence(g, fu.UNIFORM.copy(), True, 0.6))
    np.testing.assert_allclose(late, fu.emg_label_probs(g))
    # EMG says rest: vision alone
    rule.reset()
    out = rule.update(Evidence(emg14(rest=0.8, l7=0.2), v, False, 1.0))
    np.testing.assert_allclose(out, v / v.sum())
    # neither: uniform
    rule.reset()
    np.testing.assert_allclose(rule.update(Evidence(emg14(rest=0.9, l7=0.1), v, True, 2.0)), fu.UNIFORM)


def test_reliability_rule_exponents_by_hand():
    g = emg14(rest=0.0, l1=0.8, l2=0.2)
    v = vis13(l1=0.3, l2=0.7)
    rule = fu.ReliabilityRule(fu.Reliability(emg=2.0, vision=0.5))
    m = fu.emg_label_probs(g, "spread")
    want = m ** 2.0 * (v / v.sum()) ** 0.5
    want = np.where(want > 0, want, 0)
    got = rule(g, v)
    np.testing.assert_allclose(got[:2], want[:2] / want.sum(), rtol=1e-6)
    # vision weight 0: EMG alone, tempered
    only = fu.ReliabilityRule(fu.Reliability(emg=1.0, vision=0.0))(g, v)
    np.testing.assert_allclose(only, m, rtol=1e-6, atol=1e-12)


def test_fit_reliability_trusts_the_informative_modality():
    rng = np.random.default_rng(3)
    n = 400
    truth = rng.integers(1, 14, n)
    emg = rng.dirichlet(np.ones(14), n)  # noise
    vision = np.full((n, 13), 0.02)
    vision[np.arange(n), truth - 1] = 0.76  # informative, a little under-confident
    rel = fu.fit_reliability(emg, vision, np.zeros(n, bool), truth)
    assert rel.emg <= 0.3 and rel.vision >= 1.5
    assert rel.fitted_on == n and rel.mean_log_prob > math.log(0.76)
    with pytest.raises(ValueError, match="no decisions"):
        fu.fit_reliability(np.zeros((0, 14)), np.zeros((0, 13)), np.zeros(0, bool), np.zeros(0, int))
    with pytest.raises(ValueError, match="1..13"):
        fu.fit_reliability(emg[:2], vision[:2], np.zeros(2, bool), np.array([0, 1]))


def test_bayes_filter_accumulates_evidence_and_keeps_a_floor():
    f = fu.BayesFilterRule(fu.Reliability(1.0, 1.0), switch_prob=0.1, n_eff=1.0)
    g = emg14(l3=0.6, l4=0.4)
    v = vis13(l3=0.6, l4=0.4)
    p1 = f(g, v)
    p2 = f(g, v)
    assert p2[2] > p1[2] > 0.5  # repeated agreement sharpens the belief
    for _ in range(50):
        p = f(g, v)
    # the sticky transition keeps every label reachable
    assert p.min() > 0
    # evidence for another label takes over after a while
    g2, v2 = emg14(l8=0.9, l3=0.1), vis13(l8=0.9, l3=0.1)
    for _ in range(30):
        p = f(g2, v2)
    assert int(np.argmax(p)) + 1 == 8
    f.reset()
    np.testing.assert_allclose(f.belief, fu.UNIFORM)
    with pytest.raises(ValueError, match="switch_prob"):
        fu.BayesFilterRule(switch_prob=1.5)


def test_make_rule_and_rules_from_config():
    rules = fu.rules_from_config(fu.RULES, {"emg": 0.5, "vision": 1.5, "fitted_on": 10, "mean_log_prob": -1.0})
    assert list(rules) == list(fu.RULES)
    assert rules["reliability"].reliability.vision == 1.5
    assert rules["paper_smoothed"].window == 10
    with pytest.raises(ValueError, match="unknown fusion rule"):
        fu.make_rule("average")


def test_expected_calibration_error_by_hand():
    # two bins: confidence 0.9 (2 of 2 right) and 0.6 (1 of 2 right)
    probs = np.zeros((4, 13))
    probs[0, 0] = probs[1, 1] = 0.9
    probs[2, 2] = probs[3, 3] = 0.6
    probs[:2, 12] = 0.1
    probs[2:, 12] = 0.4
    truth = np.array([1, 2, 3, 13])  # the last one is wrong (predicted 4)
    ece = fu.expected_calibration_error(probs, truth)
    assert ece == pytest.approx((2 * abs(1.0 - 0.9) + 2 * abs(0.5 - 0.6)) / 4)
    d = fu.reliability_diagram(probs, truth)
    assert sum(d["count"]) == 4 and len(d["edges"]) == 16
    assert fu.expected_calibration_error(np.zeros((0, 13)), np.zeros(0, int)) is None
