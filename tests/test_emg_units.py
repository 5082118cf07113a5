"""The motor-unit EMG generator (sim/emg_units.py, EmgSynthConfig(model="motor_units")): rate
coding, action-potential energy, streaming and seeds, and the physiological targets measured
with intent.emg.stats on short constant contractions (README "Synthetic EMG physiology")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.emg_physiology import FOREARM, fatigue_sweep, level_sweep, summarize_sweep
from intent.emg import stats
from intent.taxonomy import PHASE_IDS
from sim.catalog import Catalog
from sim.emg import EmgSynthConfig, SubjectEmg, fatigue_state
from sim.emg_model import MUSCLES, N_MUSCLES, armband_montage
from sim import emg_units as eu
from sim.hand import load_preshapes
from sim.protocol import subjects
from sim.trial import setup_trial

SEED = 4
MU = EmgSynthConfig.preset("motor_units_clean")


@pytest.fixture(scope="module")
def world():
    cat = Catalog()
    subj = subjects(SEED, 1)
    pre = load_preshapes()
    obj = cat.by_label(1)[0]
    setups = {(s, t): setup_trial(pre, obj, s, t, subj[0], SEED) for s in ("cw", "ccw") for t in range(2)}
    return {"subject": subj[0], "setups": setups}


def trial(world, config, session="cw", t=0, session_time=0.0, seed=SEED):
    st = world["setups"][(session, t)]
    return SubjectEmg(config, world["subject"], seed).trial(st.motion, st.spec, session, t, session_time=session_time)


@pytest.fixture(scope="module")
def pool():
    return eu.draw_pool(np.random.default_rng(0), np.full(N_MUSCLES, 300.0))


# --- the pool and its spike trains ------------------------------------------------------------------


def test_pool_follows_the_recruitment_model(pool):
    for m in range(N_MUSCLES):
        u = pool.muscle == m
        thr = pool.threshold[u]
        assert np.all(np.diff(thr) > 0)
        assert thr[-1] / thr[0] == pytest.approx(eu.RECRUITMENT_RANGE)
        assert np.allclose(np.diff(np.log(thr)), np.log(thr[1] / thr[0]))  # exponential spread
        assert pool.peak_hz[u][0] == eu.PEAK_RATE_FIRST_HZ
        # the last unit reaches its peak rate exactly at full excitation
        last = np.flatnonzero(u)[-1]
        assert eu.MIN_RATE_HZ + pool.gain_hz[last] * (1.0 - pool.threshold[last]) == pytest.approx(pool.peak_hz[last])
    assert np.all((pool.isi_cv >= 0.10) & (pool.isi_cv <= 0.20))
    r = pool.rates(np.full(N_MUSCLES, 0.1))
    below = pool.threshold > 0.1
    assert np.all(r[below] == 0) and np.all(r[~below] >= eu.MIN_RATE_HZ)


def test_spike_trains_fire_at_the_rate_coded_rate_with_the_units_variability(pool):
    level = 0.3
    t = np.arange(0.0, 20.0, eu_grid := 0.005)
    exc = np.full((len(t), N_MUSCLES), level)
    units = np.flatnonzero(pool.muscle == MUSCLES.index("EDC"))
    times, who = eu.spike_trains(pool, t, exc, np.random.default_rng(1), units)
    assert np.all(np.diff(times) >= 0) and set(np.unique(who)) <= set(units)
    expected = pool.rates(exc[0])
    for u in units[::10]:
        ft = times[who == u]
        if expected[u] == 0:
            assert len(ft) == 0
            continue
        isi = np.diff(ft)
        # independent check against the rate-coding formula and the unit's own CV
        assert 1.0 / isi.mean() == pytest.approx(expected[u], rel=0.03)
        assert isi.std() / isi.mean() == pytest.approx(pool.isi_cv[u], abs=0.04)
    assert eu_grid == 0.005


def test_bipolar_energy_closed_form_matches_numerical_integration():
    t = np.linspace(-0.05, 0.05, 200001)
    for w, d in ((0.001, 0.005), (0.003, 0.002), (0.002, 0.0)):
        s = eu.ricker(t, w) - eu.ricker(t - d, w)
        assert float(eu.bipolar_ricker_energy(np.array(w), np.array(d))) == pytest.approx(
            np.sum(s * s) * (t[1] - t[0]), rel=1e-4)


def test_volume_conductor_amplitude_falls_and_width_grows_with_distance(pool):
    near = eu.unit_geometry(pool, armband_montage(16))
    amp, width, dist = near
    on = np.isfinite(dist)
    # for every unit: the nearer electrode sees a larger and narrower action potential
    u = np.flatnonzero(pool.segment == eu.SEGMENTS.index("forearm"))[:50]
    for k in u:
        order = np.argsort(dist[:, k])
        assert np.all(np.diff(amp[order, k]) <= 0) and np.all(np.diff(width[order, k]) >= 0)
    assert np.all(amp[~on] == 0)
    r = np.array([0.0, 0.5, 1.0, 2.0, 4.0])
    g, e = eu.distance_gain(r), eu.end_effect_gain(r)
    assert g[0] == pytest.approx(1.0) and np.all(np.diff(g) < 0)
    # the fibre-end wave is small under the electrode but decays slowly: it dominates far away
    assert e[0] == pytest.approx(eu.END_EFFECT) and np.all(np.diff(e) < 0)
    assert e[0] < 0.1 * g[0] and e[-1] > 10 * g[-1]


def test_ricker_cross_and_unit_energy_closed_forms_match_numerical_integration():
    t = np.linspace(-0.06, 0.06, 240001)
    dt = t[1] - t[0]
    for a, b, tau in ((0.001, 0.0025, 0.0), (0.002, 0.0025, 0.004), (0.0007, 0.003, -0.002)):
        num = np.sum(eu.ricker(t, a) * eu.ricker(t - tau, b)) * dt
        assert float(eu.ricker_cross(a, b, tau)) == pytest.approx(num, rel=1e-4, abs=1e-12)
    for an, w, d, ae, we, de in ((1.0, 0.002, 0.005, 0.3, 0.0025, 0.0125), (0.5, 0.001, 0.0025, 2.0, 0.0025, 0.003)):
        s = an * (eu.ricker(t, w) - eu.ricker(t - d, w)) + ae * eu.ricker(t - de, we)
        assert float(eu.unit_energy(an, w, d, ae, we, de)) == pytest.approx(np.sum(s * s) * dt, rel=1e-4)


def test_excitation_map_makes_the_expected_amplitude_linear_in_activation(pool):
    """The pool's drive for an activation is the excitation whose expected RMS at the belly
    electrode (the rate-weighted sum of action-potential energies, computed here directly from
    the pool) is that fraction of the MVC RMS."""
    from sim.emg_model import MUSCLE_TABLE, Electrode
    belly = tuple(Electrode(mu.segment, mu.u, mu.v) for mu in MUSCLE_TABLE)
    amp, width, dist = eu.unit_geometry(pool, belly)
    levels = np.array([0.1, 0.2, 0.4, 0.7, 1.0])
    ratios = []
    exc = pool.excitation(np.repeat(levels[:, None], N_MUSCLES, axis=1))
    assert np.all(np.diff(exc, axis=0) > 0) and np.allclose(exc[-1], 1.0, atol=1e-3)
    for m in range(N_MUSCLES):
        u = np.flatnonzero(pool.muscle == m)
        cv = 100.0 * pool.cv_m_s[u]
        energy = eu.unit_energy(amp[m, u], width[m, u] / cv, pool.ied_cm[u] / cv,
                                pool.size[u] * eu.end_effect_gain(dist[m, u]), eu.END_EFFECT_WIDTH_CM / cv,
                                pool.half_len_cm[u] / cv)
        def rms(e):
            return math.sqrt(float(pool.rates(np.full(N_MUSCLES, e))[u] @ energy)) / 300.0  # 300 uV at MVC

        for e, level in zip(exc[:, m], levels):
            # a recruitment step (8 Hz x the new unit's energy) can jump over the level: the map
            # then lands on the step, so the level lies between the amplitudes just either side
            assert rms(e - 1e-3) <= level * 1.01 and rms(e + 1e-3) >= level * 0.99, (m, level)
            ratios.append(rms(e) / level)
    assert np.median(ratios) == pytest.approx(1.0, abs=0.03)
    # driven by the activation itself, the pool would be far from linear near onset
    raw = [math.sqrt(float(pool.rates(np.full(N_MUSCLES, 0.1))[u] @ energy))]
    assert raw[0] / 300.0 > 0.15


# --- the generator ----------------------------------------------------------------------------------


def test_model_option_and_presets():
    assert EmgSynthConfig().model == "noise" and EmgSynthConfig.preset("paper").model == "noise"
    assert EmgSynthConfig.preset("motor_units").model == "motor_units"
    assert EmgSynthConfig.preset("noise") == EmgSynthConfig()  # the default's model by name: same data
    assert EmgSynthConfig.preset("fatigue", model="motor_units").fatigue == 1.0
    with pytest.raises(ValueError, match=r"EmgSynthConfig\.model\b.*noise"):
        EmgSynthConfig(model="spikes")
    assert EmgSynthConfig.from_dict(MU.to_dict()) == MU
    assert SubjectEmg(EmgSynthConfig(), 0, SEED).pool is None
    with pytest.raises(RuntimeError, match="no motor units"):
        SubjectEmg(EmgSynthConfig(), 0, SEED).unit_geometry(0)


def test_motor_unit_trial_shape_phases_and_determinism(world):
    tr = trial(world, EmgSynthConfig.preset("motor_units")).result()
    assert tr.emg.shape == (6250, 12) and np.isfinite(tr.emg).all() and tr.info["model"] == "motor_units"
    again = trial(world, EmgSynthConfig.preset("motor_units")).result()
    np.testing.assert_array_equal(tr.emg, again.emg)
    other = trial(world, EmgSynthConfig.preset("motor_units"), seed=SEED + 1).result()
    assert not np.array_equal(tr.emg, other.emg)
    y = stats.bandpass(tr.emg, tr.fs)
    rms = {k: np.sqrt(np.mean(y[tr.phase == v] ** 2, axis=0)) for k, v in PHASE_IDS.items()}
    hand = [MUSCLES.index(m) for m in ("FDS", "ECR", "FCU")]
    assert np.all(rms["grasp"][hand] > 3 * rms["rest"][hand])
    assert 1e-5 < np.median(rms["grasp"]) < 1e-3  # tens to hundreds of microvolts


@pytest.mark.parametrize("preset", ["motor_units", "motor_units_artifacts"])
def test_motor_unit_streaming_equals_whole_trial(world, preset):
    cfg = EmgSynthConfig.preset(preset, bad_channel=1.0, bad_channel_mode="noisy")
    whole = trial(world, cfg, "ccw", 1, 600.0).result().emg
    for sizes in ([7, 1000], [1, 499, 500, 3, 2000]):
        stream = trial(world, cfg, "ccw", 1, 600.0)
        parts, i = [], 0
        while stream.remaining:
            parts.append(stream.read(sizes[i % len(sizes)]))
            i += 1
        np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_any_channel_count_and_rate(world):
    st = world["setups"][("cw", 0)]
    for cfg, shape in ((EmgSynthConfig(model="motor_units", n_channels=8, fs=1000.0), (4000, 8)),
                       (EmgSynthConfig(model="motor_units", n_channels=3, muscles=("EDC", "FDS", "BIC"), fs=4000.0),
                        (16000, 3))):
        tr = SubjectEmg(cfg, world["subject"], SEED).trial(st.motion, st.spec, "cw", 0).result()
        assert tr.emg.shape == shape and np.isfinite(tr.emg).all() and np.std(tr.emg, axis=0).min() > 0


def test_mvc_recordings_reach_the_calibrated_amplitude(world):
    model = SubjectEmg(MU, world["subject"], SEED)
    mvc = model.mvc_recordings(seconds=2.0)  # ramp from 0.6 s, full effort from 1.1 s
    assert [m for m, _ in mvc] == list(MUSCLES)
    ref = stats.mvc_rms([x for _, x in mvc], MU.fs)
    # calibrated at the belly; placement error and the subject's MVC effort lower it somewhat
    ratio = ref * 1e6 / model.phys.mvc_uv
    assert 0.3 < np.median(ratio) < 1.3
    tr = trial(world, MU).result()
    rms, _ = stats.window_stats(stats.bandpass(tr.emg, tr.fs), tr.fs, 0.5)
    assert np.all(ref > rms.max(axis=0))


def test_electrode_shift_moves_electrodes_relative_to_units(world):
    cfg = EmgSynthConfig.preset("motor_units_clean", electrode_shift_cm=1.5)
    a, b = SubjectEmg(MU, world["subject"], SEED), SubjectEmg(cfg, world["subject"], SEED)
    np.testing.assert_array_equal(a.unit_geometry(0)[0], b.unit_geometry(0)[0])
    assert not np.allclose(a.unit_geometry(1)[0], b.unit_geometry(1)[0])
    np.testing.assert_array_equal(trial(world, MU, "cw").result().emg, trial(world, cfg, "cw").result().emg)
    assert not np.allclose(trial(world, MU, "ccw").result().emg, trial(world, cfg, "ccw").result().emg)


def test_fatigue_in_a_trial_lowers_median_frequency_and_raises_amplitude(world):
    late = 1500.0
    fresh = trial(world, MU, session_time=late).result()
    tired = trial(world, MU.replace(fatigue=1.0), session_time=late).result()
    g = fresh.phase == PHASE_IDS["grasp"]
    yf, yt = stats.bandpass(fresh.emg[g], fresh.fs), stats.bandpass(tired.emg[g], tired.fs)
    fore = [MUSCLES.index(m) for m in FOREARM]
    ratio = stats.median_frequency(yt, tired.fs)[fore] / stats.median_frequency(yf, fresh.fs)[fore]
    predicted = 1.0 - eu.FATIGUE_CV_DROP * fatigue_state(0, late)  # forearm weights 0.7-1.0
    assert np.median(ratio) < 1.0 - 0.5 * (1.0 - predicted)
    assert np.median(np.std(yt, axis=0)[fore] / np.std(yf, axis=0)[fore]) > 1.1
    start = trial(world, MU.replace(fatigue=1.0), session_time=0.0).result().emg
    np.testing.assert_array_equal(start, trial(world, MU, session_time=0.0).result().emg)


def test_contraction_input_is_checked():
    model = SubjectEmg(MU, 0, SEED)
    with pytest.raises(ValueError, match="activation must be"):
        model.contraction(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="fractions of MVC"):
        model.contraction(np.full((10, N_MUSCLES), 1.5))
    with pytest.raises(ValueError, match="fatigue_level"):
        model.contraction(np.zeros((10, N_MUSCLES)), fatigue_level=2.0)
    x = model.contraction(np.full((800, N_MUSCLES), 0.2), key=3)
    np.testing.assert_array_equal(x, model.contraction(np.full((800, N_MUSCLES), 0.2), key=3))


# --- physiological targets (README "Synthetic EMG physiology") --------------------------------------

LOW, HIGH = (0.05, 0.10, 0.15), (0.6, 0.8)


@pytest.fixture(scope="module")
def sweeps():
    out = {}
    for model in ("noise", "motor_units"):
        cfg = EmgSynthConfig.preset("clean", model=model)
        out[model] = level_sweep(cfg, SEED, subjects=(0, 1), levels=LOW + (0.3,) + HIGH, seconds=1.6)
    return out


def _forearm(sw, key):
    idx = [sw["channels"].index(c) for c in FOREARM]
    return sw[key][:, :, idx]


def test_kurtosis_falls_with_contraction_level(sweeps):
    k = _forearm(sweeps["motor_units"], "kurtosis")
    nl = len(LOW)
    assert np.median(k[:, :nl]) > 1.0  # super-Gaussian below 20 % MVC
    assert abs(np.median(k[:, -len(HIGH):])) < 0.5  # near Gaussian above 60 %
    assert np.median(k[:, 0]) > np.median(k[:, nl]) > np.median(k[:, -1]) - 0.1
    # the noise model is Gaussian at every level: what the motor units are for
    assert np.all(np.abs(np.median(_forearm(sweeps["noise"], "kurtosis"), axis=(0, 2))) < 0.3)


def test_median_frequency_of_forearm_channels_in_range(sweeps):
    f = _forearm(sweeps["motor_units"], "median_frequency_hz")
    assert 60.0 <= np.median(f) <= 120.0
    assert np.percentile(f[:, 1:], 10) >= 50.0 and np.percentile(f[:, 1:], 90) <= 140.0


def test_median_frequency_falls_with_fatigue_as_conduction_velocity():
    fs = fatigue_sweep(EmgSynthConfig.preset("clean", model="motor_units"), SEED, subjects=(0,), level=0.3,
                       fatigue_levels=(0.0, 0.5, 1.0), seconds=1.6)
    idx = [fs["channels"].index(c) for c in FOREARM]
    ratio = fs["median_frequency_hz"][:, :, idx] / fs["median_frequency_hz"][:, :1, idx]
    predicted = fs["predicted_ratio"][:, idx]
    for j in (1, 2):  # a spectrum stretched by the CV factor: the median frequency scales with it
        assert np.median(ratio[:, j]) == pytest.approx(np.median(predicted[j]), abs=0.04)


def test_correlation_falls_with_electrode_distance():
    cfg = EmgSynthConfig(model="motor_units", n_channels=16, mains_hz=0.0, mains_uv=0.0, noise_floor_uv=0.2,
                         dc_offset_uv=0.0, electrode_sd_cm=0.0)
    sw = level_sweep(cfg, SEED, subjects=(0,), levels=(0.2, 0.4), seconds=1.6)
    rows = summarize_sweep(sw)["correlation_vs_distance"]
    near = next(r for r in rows if r["distance_cm"] == [0.0, 2.0])  # neighbours 1.6 cm apart
    med = [r["median"] for r in rows if r["median"] is not None and math.isfinite(r["distance_cm"][0])]
    assert near["n"] > 0 and med[0] == near["median"]
    # falls with distance, bin after bin, from neighbours sharing much of their signal
    assert np.all(np.diff(med) < 0.02) and near["median"] > 0.3
    assert near["median"] > 1.5 * med[2] and near["median"] > 4.0 * med[-1]


def test_rms_grows_sublinearly_with_the_number_of_active_units(pool):
    """Independent trains sum incoherently (Day and Hulliger 2001): the signal of n units is the
    exact sum of each unit's own signal, its power the sum of their powers (within the small
    chance correlations of independent trains), so its RMS grows as sqrt(n) for like units and
    stays far below the sum of their RMS values."""
    fs = 1562.5
    geo = eu.unit_geometry(pool, armband_montage(8))
    units = np.random.default_rng(0).permutation(np.flatnonzero(pool.muscle == MUSCLES.index("EDC")))[:32]
    t = np.arange(-0.05, 2.0, 0.005)
    exc = np.full((len(t), N_MUSCLES), 1.0)
    times, who = eu.spike_trains(pool, t, exc, np.random.default_rng(9), units)
    n = int(2.0 * fs)

    def signal_of(sel):
        keep = np.isin(who, sel)
        return eu.UnitSignal(pool, geo, fs, np.ones(N_MUSCLES), times[keep], who[keep], sel).block(0, n)

    whole = signal_of(units)
    parts = [signal_of(units[k:k + 1]) for k in range(len(units))]
    np.testing.assert_allclose(np.sum(parts, axis=0), whole, rtol=1e-9, atol=1e-9 * np.abs(whole).max())
    power = np.mean(whole ** 2, axis=0)
    part_power = np.sum([np.mean(p ** 2, axis=0) for p in parts], axis=0)
    strong = power > 0.05 * power.max()
    np.testing.assert_allclose(power[strong], part_power[strong], rtol=0.15)
    part_rms = np.sum([np.sqrt(np.mean(p ** 2, axis=0)) for p in parts], axis=0)
    assert np.all(np.sqrt(power[strong]) < 0.6 * part_rms[strong])  # 32 like units: about 1/sqrt(32) of linear


def test_amplitude_grows_with_activation(sweeps):
    r = np.median(_forearm(sweeps["motor_units"], "rms_uv"), axis=(0, 2))
    assert np.all(np.diff(r) > 0)
    s = summarize_sweep(sweeps["motor_units"], FOREARM)["amplitude_vs_activation"]["loglog_slope"]
    assert 0.85 < s < 1.15  # the drive is calibrated so that amplitude ~ activation, as in the noise model


# --- protocol trials: what the decoders see --------------------------------------------------------


@pytest.fixture(scope="module")
def protocol_trials():
    """Eight objects of every other grasp label, repetition 1 of session cw, 2 subjects, both models."""
    cat = Catalog()
    pre = load_preshapes()
    objs = [cat.by_label(lab)[0] for lab in range(1, 14, 2)] + [cat.by_label(4)[0]]
    out = {}
    for model in ("noise", "motor_units"):
        cfg = EmgSynthConfig(model=model)
        out[model] = []
        for subj in subjects(0, 2):
            se = SubjectEmg(cfg, subj, 0)
            for obj in objs:
                st = setup_trial(pre, obj, "cw", 1, subj, 0)
                out[model].append((se, se.trial(st.motion, st.spec, "cw", 1).result()))
    return out


def test_ggs_finds_the_phases_of_motor_unit_emg(protocol_trials):
    """The paper's GGS annotation on the raw EMG finds the true phase boundaries of motor-unit
    trials about as well as of noise-model trials (driven directly by the activation, the pool's
    compressive amplitude made reach and grasp look alike: median errors 45 / 1240 / 975 ms)."""
    from intent.emg.ggs import segment_trial
    err = {}
    for model, trials in protocol_trials.items():
        e = []
        for _, tr in trials:
            true = np.flatnonzero(np.diff(tr.phase) != 0)[:3] + 1
            e.append(np.abs(np.array(segment_trial(tr.emg, 3).breakpoints) - true) / tr.fs)
        err[model] = np.median(e, axis=0)
    assert err["motor_units"][0] < 0.1 and err["motor_units"][1] < 0.6 and err["motor_units"][2] < 0.4
    assert np.all(err["motor_units"] < err["noise"] + 0.35)


def test_neighbouring_targeted_electrodes_share_more_signal_in_grasps(protocol_trials):
    """Crosstalk on the paper's targeted montage, grasp phase: neighbouring forearm electrodes
    (2-4 cm) correlate clearly, distant ones and electrodes on other segments hardly."""
    from envs.emg_physiology import subject_distances
    ds, rs = [], []
    for se, tr in protocol_trials["motor_units"]:
        d = subject_distances(se)
        iu = np.triu_indices(len(d), 1)
        ds.append(d[iu])
        rs.append(stats.correlation(stats.bandpass(tr.emg, tr.fs)[tr.phase == PHASE_IDS["grasp"]])[iu])
    d, r = np.abs(np.concatenate(ds)), np.abs(np.concatenate(rs))
    near, far = np.median(r[(d >= 2) & (d < 4)]), np.median(r[(d >= 9) & np.isfinite(d)])
    across = np.median(r[~np.isfinite(d)])
    assert near > 0.12 and near > 1.5 * far and near > 3.0 * across
