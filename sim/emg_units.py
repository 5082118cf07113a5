"""Surface EMG as the sum of motor-unit action potentials (``EmgSynthConfig(model="motor_units")``).

Per muscle a pool of motor units (Fuglevand, Winter and Patla 1993, J Neurophysiol 70:2470):

* ``n`` units (hand 60, forearm 60-90, arm 120: fewer than anatomical counts, e.g. about 120 in
  FDI (Feinstein et al. 1955) and several hundred in biceps; chosen with the volume conductor
  below, before the drive map and the fibre-end waves were added, so that the kurtosis falls
  with level as measured in real recordings: with 100-200 units per muscle the kurtosis at
  10-20 % MVC was 0.6-1.0 instead of above 1); recruitment thresholds spread exponentially
  (range 30) from ``limit / 30`` to ``limit`` of the maximal excitation, where the recruitment
  limit is 50 % for the small hand muscles (which grade force mostly by rate coding), 60 % for
  the forearm and 80 % for the arm muscles (Kukulka and Clamann 1981, Brain Res 219:45:
  recruitment complete near 50 % MVC in adductor pollicis, near 90 % in biceps);
* rate coding: a unit fires at 8 Hz when recruited and its rate rises linearly with the
  excitation to its peak rate (35 Hz for the first unit, 25 Hz for the last: the later, larger
  units reach lower peak rates, Fuglevand 1993); inter-spike intervals vary with a coefficient of
  variation of 10-20 % (per unit; Clamann 1969, Biophys J 9:1233);
* twitch sizes spread exponentially over a range of 100; a unit's action-potential amplitude
  grows with its twitch size to the power 0.2 (range 2.5: at the surface, depth matters more
  than size), its conduction velocity (CV) from 3.2 to
  4.8 m/s with its size (Andreassen and Arendt-Nielsen 1987).

The muscle's activation (fraction of MVC, ``sim.emg_model.trial_activation``: unchanged in
meaning: the EMG amplitude as a fraction of the MVC amplitude, as in the noise model) sets the
pool's excitation, the normalised drive behind recruitment and rates, through the pool's own
amplitude curve (:meth:`MotorUnitPool.excitation`): the excitation whose expected RMS at the
belly electrode is that fraction of the MVC RMS.  Without it the amplitude would grow about as
the square root of the excitation (many small, early-recruited units whose action potentials
are nearly as large at the surface as the late ones'): 10 % excitation would record 25-40 % of
the MVC amplitude, reach and return would look like the grasp, and the phase segmentation
(GGS) that labels the training data would fail (measured: boundary error 850 ms against
120 ms).  Measured surface EMG grows quasi-linearly with force in hand muscles (Lawrence and
De Luca 1983, J Appl Physiol 54:1653).  Fatigue raises the excitation (the drive needed for
the same force, up to +25 %).  The amplitude still grows sub-linearly with the number of active
units (independent trains add in power, not amplitude: Day and Hulliger 2001).

Action potentials (a volume-conductor approximation).  A unit sits at a depth and a position
across its muscle (uniform over an elliptic cross-section below a subject-specific skin and fat
layer).  Its monopolar surface potential is a triphasic wave travelling along the fibres at CV,
modelled as a Ricker wavelet whose *spatial* width grows with the distance ``R`` from the unit to
the electrode, ``W = sqrt(lambda^2 + (kappa R)^2)`` (the tissue between acts as a spatial low-pass
filter whose width scales with the distance; lambda = 0.5 cm: the length of the depolarised zone),
and whose amplitude falls as ``1 / (1 + (R / R0)^2)^q`` (R0 = 0.5 cm, q = 3: steep, the
detection volume of a bipolar pair is about a centimetre).  In time the width is ``W / CV``.
When the action potential reaches the fibre end (half the fibre region's length from the
innervation zone, ``L / CV`` after the spike) it is extinguished and leaves a non-propagating
wave that every electrode of the segment sees at the same instant (a Ricker of spatial width
1 cm, i.e. ``1 cm / CV`` in time, so fatigue stretches it like the rest), with an amplitude of
``eps exp(-R / 3 cm)`` (eps = 0.02 of the propagating wave's right under an electrode):
negligible next to a unit's own near field but decaying slowly, so neighbouring electrodes
share it.  That shared wave is what crosstalk between surface electrodes mostly is (Dimitrova,
Dimitrov and Nikitin 2002, J Electromyogr Kinesiol 12:235; Farina, Merletti, Indino,
Nazzaro and Pozzo 2002, Muscle Nerve 26:681); its size sets the correlation of neighbouring
channels (README "Synthetic EMG physiology": 0.2-0.3 at 2-4 cm on the forearm, falling with
distance).  Each channel is a bipolar pair along the fibres (inter-electrode distance 2 cm on
the forearm and arm: the SENIAM recommendation, Hermens et al. 2000; 1 cm on the small hand
muscles): the second contact sees the wave ``d / CV`` later, and the recording is the
difference.  Electrodes on another segment (hand, forearm, upper arm) see nothing of a unit.

Hence, from geometry alone: crosstalk (neighbouring muscles' units are farther, so smaller and
wider, and their fibre-end waves shared), spectra (median frequency set by widths, CV and the
bipolar spacing), and fatigue: a lower CV stretches every action potential in time by the same
factor, ``s(t) -> s(t cv1 / cv0)``, so every spectrum is compressed, ``S(f) -> S(f cv0 / cv1)``,
and the median frequency falls by the fraction CV falls (Lindstrom and Magnusson 1977;
Arendt-Nielsen and Mills 1985).  Fatigue 1 lowers CV by 20 % times the muscle's fatigue
weight, as the noise model lowers its spectrum.

Amplitude: the pool's gain per muscle is set so that the electrode over the muscle's belly sees
the subject's ``mvc_uv`` RMS at full activation (the same calibration as the noise model), from
the expected variance ``sum_u rate_u * energy_u`` of the spike trains (``unit_energy``: the
bipolar wave, the fibre-end wave and their overlap, in closed form).

Computation (vectorised): spike times per unit come from integrating each unit's rate over the
activation's time grid (phase targets ``1 + cv z`` per interval, one ``searchsorted`` over all
units), sampled on the EMG sample grid.  Every unit-electrode action potential is a Ricker
wavelet of a width between two of a fixed log-spaced set of widths (linear weights between the
two), so a block of EMG is the sparse sum of weighted impulses (``np.bincount``) convolved, per
width, with that width's wavelet (one FFT per block); the delayed second contact is a second,
negative impulse at a fractional delay (linear weights between two samples), the fibre-end
wave an impulse at a whole-sample delay.  Blocks carry the
convolution tails over, so the stream is the same for any chunking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np
from scipy import fft as sfft

from sim.emg_model import MUSCLE_TABLE, N_MUSCLES, SEGMENT_CIRCUMFERENCE, Electrode

# --- the pool's parameters ---------------------------------------------------------------------

RECRUITMENT_RANGE = 30.0  # ratio of the last to the first unit's threshold (Fuglevand 1993)
TWITCH_RANGE = 100.0  # ratio of the largest to the smallest twitch (Fuglevand 1993)
MIN_RATE_HZ = 8.0  # rate at recruitment
PEAK_RATE_FIRST_HZ = 35.0  # peak rate of the first-recruited unit
PEAK_RATE_DROP_HZ = 10.0  # the last unit peaks this much lower
ISI_CV = (0.10, 0.20)  # range of units' inter-spike-interval coefficient of variation
CV_RANGE_M_S = (3.2, 4.8)  # conduction velocity of the smallest / largest unit
AMPLITUDE_EXPONENT = 0.2  # action-potential amplitude ~ twitch size ** this (range 100 ** 0.2 = 2.5)
FATIGUE_CV_DROP = 0.20  # CV falls by this fraction at fatigue 1 (x muscle weight)
FATIGUE_DRIVE_RISE = 0.25  # excitation rises by this fraction at fatigue 1 (x muscle weight)
MAX_EXCITATION = 1.5

# volume conductor
LAMBDA_CM = 0.5  # spatial width of a unit right under the electrode
KAPPA = 1.0  # width growth per cm of distance
R0_CM = 0.5  # amplitude fall-off distance (about the contacts' radius)
AMPLITUDE_POWER = 3.0  # amplitude ~ 1 / (1 + (R/R0)^2) ** this
END_EFFECT = 0.02  # the fibre-end potential's amplitude at zero distance (of a near wave's at zero)
END_EFFECT_CM = 3.0  # its decay length
END_EFFECT_WIDTH_CM = 1.0  # its spatial width (the extinguishing action potential's length): 2.5 ms at 4 m/s
MIN_RELATIVE_AMPLITUDE = 2e-3  # unit-electrode pairs weaker than this (of the nearest) are left out

# per muscle: units, recruitment limit, half-depth of the cross-section (cm), extra depth below
# the skin (cm: deep muscles under superficial ones), inter-electrode distance (cm), half-length of
# the fibre region along the limb (cm)
_POOL = {
    "FDI": (60, 0.5, 0.5, 0.0, 1.0, 1.5), "APB": (60, 0.5, 0.4, 0.0, 1.0, 1.5),
    "FDM": (60, 0.5, 0.4, 0.0, 1.0, 1.5), "EI": (60, 0.6, 0.3, 0.8, 2.0, 3.0),
    "EDC": (90, 0.6, 0.6, 0.0, 2.0, 5.0), "FDS": (90, 0.6, 0.7, 0.3, 2.0, 5.0),
    "BRD": (72, 0.6, 0.6, 0.0, 2.0, 5.0), "ECR": (72, 0.6, 0.6, 0.0, 2.0, 5.0),
    "ECU": (72, 0.6, 0.5, 0.0, 2.0, 5.0), "FCU": (72, 0.6, 0.6, 0.0, 2.0, 5.0),
    "BIC": (120, 0.8, 1.5, 0.0, 2.0, 6.0), "TRI": (120, 0.8, 1.5, 0.0, 2.0, 6.0),
}
_FAT_CM = {"hand": 0.2, "forearm": 0.3, "arm": 0.4}  # skin and fat over the muscles (x U(0.7, 1.5))

# the width basis (s): log-spaced; every action potential's width lies between two of these
_WIDTH_LO, _WIDTH_RATIO, _N_WIDTHS = 3e-4, 1.2, 20


@dataclass
class MotorUnitPool:
    """One subject's motor units, all muscles concatenated (arrays of length ``n_units``)."""

    muscle: np.ndarray  # int, the unit's muscle
    threshold: np.ndarray  # excitation (fraction of maximal) at recruitment
    gain_hz: np.ndarray  # rate rise per unit excitation
    peak_hz: np.ndarray
    isi_cv: np.ndarray
    cv_m_s: np.ndarray  # conduction velocity
    size: np.ndarray  # action-potential amplitude factor (muscle gain included)
    v_cm: np.ndarray  # position around the segment (skin coordinate of the unit's projection)
    depth_cm: np.ndarray  # below the skin
    u_cm: np.ndarray  # centre of the fibres along the limb
    half_len_cm: np.ndarray  # half-length of the fibre region
    ied_cm: np.ndarray  # inter-electrode distance of the electrodes over this muscle
    segment: np.ndarray  # int index into SEGMENTS
    #: the activation -> excitation map (:meth:`excitation`): per muscle, the expected RMS at the
    #: belly electrode (fraction of the muscle's MVC RMS) ``drive_rms (N_MUSCLES, G)`` at the
    #: excitations ``drive_grid (G,)``; set by :func:`draw_pool`
    drive_grid: Optional[np.ndarray] = None
    drive_rms: Optional[np.ndarray] = None

    @property
    def n_units(self) -> int:
        return len(self.muscle)

    def rates(self, excitation: np.ndarray, units: Optional[np.ndarray] = None) -> np.ndarray:
        """Firing rates (Hz) ``(..., units)`` for the excitation of each unit's muscle,
        ``excitation`` ``(..., N_MUSCLES)``."""
        u = np.arange(self.n_units) if units is None else units
        e = excitation[..., self.muscle[u]]
        r = MIN_RATE_HZ + self.gain_hz[u] * (e - self.threshold[u])
        return np.where(e >= self.threshold[u], np.minimum(r, self.peak_hz[u]), 0.0)

    def excitation(self, activation: np.ndarray) -> np.ndarray:
        """The pool's excitation ``(..., N_MUSCLES)`` for a muscle activation (fraction of MVC)
        ``(..., N_MUSCLES)``: the excitation whose expected RMS at the muscle's belly electrode is
        that fraction of the MVC RMS, so that the amplitude is linear in the activation as in the
        noise model (and quasi-linear in force as measured, Lawrence and De Luca 1983).  The
        pool's RMS grows with its excitation much faster than linearly near recruitment onset
        (many small units recruited early) and slower later: driven by the activation itself, 10 %
        MVC would record 25-40 % of the MVC amplitude and every phase of a grasp would look
        alike."""
        a = np.asarray(activation, dtype=np.float64)
        out = np.empty_like(a)
        for m in range(a.shape[-1]):
            out[..., m] = np.interp(a[..., m], self.drive_rms[m], self.drive_grid)
        return out


SEGMENTS: Tuple[str, ...] = ("hand", "forearm", "arm")


def draw_pool(rng: np.random.Generator, mvc_uv: np.ndarray) -> MotorUnitPool:
    """A subject's pools (all draws from ``rng``), each muscle's gain calibrated so that an
    electrode over its belly records ``mvc_uv[m]`` RMS at full activation."""
    cols = {k: [] for k in MotorUnitPool.__dataclass_fields__}
    for m, mu in enumerate(MUSCLE_TABLE):
        n, limit, half_depth, extra, ied, half_len = _POOL[mu.name]
        i = np.arange(n)
        thr = limit * np.exp(math.log(RECRUITMENT_RANGE) * i / (n - 1)) / RECRUITMENT_RANGE
        peak = PEAK_RATE_FIRST_HZ - PEAK_RATE_DROP_HZ * i / (n - 1)
        gain = (peak[-1] - MIN_RATE_HZ) / (1.0 - limit)  # the last unit reaches its peak at excitation 1
        twitch = np.exp(math.log(TWITCH_RANGE) * i / (n - 1))
        size = twitch ** AMPLITUDE_EXPONENT
        cv = CV_RANGE_M_S[0] + (CV_RANGE_M_S[1] - CV_RANGE_M_S[0]) * np.log(twitch) / math.log(TWITCH_RANGE)
        cv = cv * np.exp(rng.normal(0.0, 0.05, n))
        isi = rng.uniform(*ISI_CV, n)
        # uniform over the elliptic cross-section (half-width across, half-depth down)
        rad = np.sqrt(rng.random(n))
        ang = rng.uniform(0.0, 2.0 * math.pi, n)
        fat = _FAT_CM[mu.segment] * rng.uniform(0.7, 1.5)
        v = mu.v + mu.half_width * rad * np.cos(ang)
        depth = fat + extra + half_depth * (1.0 + rad * np.sin(ang))
        cols["muscle"].append(np.full(n, m))
        cols["threshold"].append(thr)
        cols["gain_hz"].append(np.full(n, gain))
        cols["peak_hz"].append(peak)
        cols["isi_cv"].append(isi)
        cols["cv_m_s"].append(cv)
        cols["size"].append(size)
        cols["v_cm"].append(v)
        cols["depth_cm"].append(depth)
        cols["u_cm"].append(np.full(n, mu.u))
        cols["half_len_cm"].append(np.full(n, half_len))
        cols["ied_cm"].append(np.full(n, ied))
        cols["segment"].append(np.full(n, SEGMENTS.index(mu.segment)))
    pool = MotorUnitPool(**{k: np.concatenate(v) for k, v in cols.items() if v})
    pool.muscle = pool.muscle.astype(np.int64)
    pool.segment = pool.segment.astype(np.int64)
    # calibration: expected variance at full activation at the belly electrode
    belly = tuple(Electrode(mu.segment, mu.u, mu.v) for mu in MUSCLE_TABLE)
    amp, width, dist = unit_geometry(pool, belly)
    rate = pool.rates(np.ones(N_MUSCLES))
    energies = []
    for m in range(N_MUSCLES):
        u = np.flatnonzero(pool.muscle == m)
        cv = 100.0 * pool.cv_m_s[u]
        energy = unit_energy(amp[m, u], width[m, u] / cv, pool.ied_cm[u] / cv, pool.size[u] * end_effect_gain(dist[m, u]),
                             END_EFFECT_WIDTH_CM / cv, pool.half_len_cm[u] / cv)
        pool.size[u] *= mvc_uv[m] / math.sqrt(float(np.sum(rate[u] * energy)))
        energies.append(energy / float(np.sum(rate[u] * energy)))
    # expected RMS (fraction of MVC) against excitation: piecewise linear in the rates between the
    # thresholds, a step of 8 Hz x energy at each (the grid holds both sides of every threshold)
    grid = np.unique(np.concatenate([np.linspace(0.0, 1.0, 1001), pool.threshold,
                                     np.nextafter(pool.threshold, 0.0)]))
    pool.drive_grid = grid
    pool.drive_rms = np.empty((N_MUSCLES, len(grid)))
    for m in range(N_MUSCLES):
        u = np.flatnonzero(pool.muscle == m)
        r = pool.rates(np.repeat(grid[:, None], N_MUSCLES, axis=1), u)  # (G, units of m)
        pool.drive_rms[m] = np.sqrt(np.maximum.accumulate(r @ energies[m]))
    return pool


def unit_geometry(pool: MotorUnitPool, electrodes: Sequence[Electrode]) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(amplitude, spatial width cm, distance cm)``, each ``(electrodes, units)``: what every
    electrode sees of every unit (amplitude includes the unit's size; 0 across segments)."""
    C, U = len(electrodes), pool.n_units
    amp = np.zeros((C, U))
    dist = np.full((C, U), np.inf)
    for c, e in enumerate(electrodes):
        on = pool.segment == SEGMENTS.index(e.segment)
        circ = SEGMENT_CIRCUMFERENCE[e.segment]
        dv = np.abs(pool.v_cm[on] - e.v) % circ
        dv = np.minimum(dv, circ - dv)
        du = np.maximum(np.abs(pool.u_cm[on] - e.u) - pool.half_len_cm[on], 0.0)
        dist[c, on] = np.sqrt(dv * dv + du * du + pool.depth_cm[on] ** 2)
        amp[c, on] = pool.size[on] * distance_gain(dist[c, on])
    width = np.sqrt(LAMBDA_CM ** 2 + (KAPPA * np.where(np.isfinite(dist), dist, 0.0)) ** 2)
    return amp, width, dist


def distance_gain(r: np.ndarray) -> np.ndarray:
    """Amplitude of a unit's propagating action potential at distance ``r`` (cm) relative to right
    under the electrode."""
    return (1.0 + (r / R0_CM) ** 2) ** -AMPLITUDE_POWER


def end_effect_gain(r: np.ndarray) -> np.ndarray:
    """Amplitude of a unit's fibre-end (non-propagating) potential at distance ``r`` (cm), relative
    to its propagating wave right under an electrode: small, but it decays slowly and reaches
    every electrode of the segment at the same instant, so it is what neighbouring electrodes
    share (crosstalk is mostly this component: Dimitrova et al. 2002, Farina et al. 2002)."""
    return END_EFFECT * np.exp(-np.asarray(r, dtype=np.float64) / END_EFFECT_CM)


def ricker(t: np.ndarray, w: np.ndarray) -> np.ndarray:
    x2 = (t / w) ** 2
    return (1.0 - x2) * np.exp(-0.5 * x2)


def ricker_cross(a: np.ndarray, b: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``integral r(t / a) r((t - tau) / b) dt`` for Ricker wavelets of widths ``a`` and ``b``:
    ``r(x) = -g''(x)`` for the Gaussian ``g``, so this is ``a^2 b^2`` times the fourth derivative of
    the Gaussians' cross-correlation, ``sqrt(2 pi) a^3 b^3 / s^5 (y^4 - 6 y^2 + 3) exp(-y^2 / 2)``
    with ``s^2 = a^2 + b^2``, ``y = tau / s``."""
    a, b, tau = (np.asarray(v, dtype=np.float64) for v in (a, b, tau))
    s = np.sqrt(a * a + b * b)
    y = tau / s
    return math.sqrt(2.0 * math.pi) * a ** 3 * b ** 3 / s ** 5 * (y ** 4 - 6.0 * y ** 2 + 3.0) * np.exp(-0.5 * y * y)


def unit_energy(a_near: np.ndarray, w: np.ndarray, delay: np.ndarray, a_end: np.ndarray, w_end: np.ndarray,
                end_delay: np.ndarray) -> np.ndarray:
    """Energy of one action potential at an electrode: the bipolar propagating wave
    ``a_near (r(t / w) - r((t - delay) / w))`` plus the fibre-end wave ``a_end r((t - end_delay) / w_end)``."""
    cross = ricker_cross(w, w_end, end_delay) - ricker_cross(w, w_end, end_delay - delay)
    return (a_near ** 2 * bipolar_ricker_energy(w, delay) + a_end ** 2 * ricker_cross(w_end, w_end, 0.0)
            + 2.0 * a_near * a_end * cross)


def bipolar_ricker_energy(w: np.ndarray, delay: np.ndarray) -> np.ndarray:
    """``integral (r(t/w) - r((t - delay)/w))^2 dt`` for the Ricker wavelet r (unit peak), in closed
    form: ``2 (E0 - R(delay))`` with ``E0 = 3 sqrt(pi) w / 4`` and the wavelet's autocorrelation
    ``R(tau) = sqrt(pi) w / 16 (x^4 - 12 x^2 + 12) exp(-x^2 / 4)``, ``x = tau / w``."""
    w = np.asarray(w, dtype=np.float64)
    x = np.asarray(delay, dtype=np.float64) / w
    r = math.sqrt(math.pi) * w / 16.0 * (x ** 4 - 12.0 * x ** 2 + 12.0) * np.exp(-x * x / 4.0)
    return 2.0 * (0.75 * math.sqrt(math.pi) * w - r)


def width_basis(fs: float) -> Tuple[np.ndarray, np.ndarray, int]:
    """``(widths s (J,), wavelets (L, J), centre sample)``: the Ricker wavelets of the basis
    widths sampled at ``fs``, all centred on the same sample."""
    widths = _WIDTH_LO * _WIDTH_RATIO ** np.arange(_N_WIDTHS)
    centre = int(math.ceil(4.5 * widths[-1] * fs))
    t = (np.arange(2 * centre + 1) - centre) / fs
    return widths, ricker(t[:, None], widths[None, :]), centre


def _width_bins(w: np.ndarray, widths: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """``(j, weight of j + 1)``: each width ``w`` (s) between basis widths ``j`` and ``j + 1``
    (log-linear weights)."""
    wf = np.clip(np.log(w / widths[0]) / math.log(_WIDTH_RATIO), 0.0, len(widths) - 1 - 1e-9)
    j = np.floor(wf).astype(np.int64)
    return j, wf - j


# --- spike trains -------------------------------------------------------------------------------


def spike_trains(pool: MotorUnitPool, t_grid: np.ndarray, excitation: np.ndarray, rng: np.random.Generator,
                 units: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Firing times ``(times s, unit index)`` (sorted by time) of ``units`` (default: all) for the
    excitation ``(len(t_grid), N_MUSCLES)`` on a uniform time grid (linear in between).

    Each unit's phase is the integral of its rate; it fires when the phase passes its next target,
    targets spaced ``max(1 + cv z, 0.3)`` apart (renewal: independent intervals of CV ``cv`` at a
    constant rate), the first one uniform in (0, 1] (a random phase at the start)."""
    if units is None:
        units = np.arange(pool.n_units)
    units = np.asarray(units, dtype=np.int64)
    if len(units) == 0 or len(t_grid) < 2:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    dt = float(t_grid[1] - t_grid[0])
    rate = pool.rates(excitation, units)  # (n, U)
    theta = np.concatenate([np.zeros((1, len(units))), np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt, axis=0)])
    total = theta[-1]
    cv = pool.isi_cv[units]
    n_targets = np.ceil(total * (1.0 + 3.0 * cv) + 4.0).astype(np.int64)
    owner = np.repeat(np.arange(len(units)), n_targets)
    steps = np.maximum(1.0 + cv[owner] * rng.standard_normal(len(owner)), 0.3)
    first = np.concatenate([[0], np.cumsum(n_targets)[:-1]])
    steps[first] = rng.random(len(units))  # random initial phase: the first target in [0, 1)
    steps[first] = np.maximum(steps[first], 1e-9)
    cum = np.cumsum(steps)
    targets = cum - np.repeat(cum[first] - steps[first], n_targets)
    keep = targets <= total[owner]
    targets, owner = targets[keep], owner[keep]
    # one searchsorted over all units: offset each unit's phase by a constant larger than any phase
    span = float(total.max()) + 10.0
    offset = np.arange(len(units)) * span
    flat = (theta + offset[None, :]).T.ravel()
    k = np.searchsorted(flat, targets + offset[owner], side="left")
    n = len(t_grid)
    local = k - owner * n
    local = np.clip(local, 1, n - 1)
    th0 = theta[local - 1, owner]
    th1 = theta[local, owner]
    frac = np.where(th1 > th0, (targets - th0) / np.where(th1 > th0, th1 - th0, 1.0), 0.0)
    times = t_grid[0] + (local - 1 + np.clip(frac, 0.0, 1.0)) * dt
    order = np.argsort(times, kind="stable")
    return times[order], units[owner[order]]


# --- the signal -----------------------------------------------------------------------------------


class UnitSignal:
    """The motor units' signal at the electrodes (microvolts, before the amplifier), in blocks.

    ``geometry``: :func:`unit_geometry` of this session's electrode placement; ``cv_scale`` (N_MUSCLES,):
    the fatigue factor of every muscle's conduction velocity; spikes ``(times s, units)`` from
    :func:`spike_trains`; ``t0``: the time of sample 0.  ``block(s0, B)`` returns samples
    ``s0 .. s0 + B`` and must be called for consecutive blocks; spikes before ``t0`` (a lead-in)
    are folded into the first block's carried tail."""

    def __init__(self, pool: MotorUnitPool, geometry: Tuple[np.ndarray, np.ndarray, np.ndarray], fs: float,
                 cv_scale: np.ndarray, spike_times: np.ndarray, spike_units: np.ndarray, units: np.ndarray) -> None:
        self.fs = float(fs)
        amp, wsp, dist = geometry
        C = amp.shape[0]
        self.C = C
        widths, self._basis, self._centre = width_basis(fs)
        J = len(widths)
        self.J = J
        units = np.asarray(units, dtype=np.int64)
        cv = 100.0 * pool.cv_m_s[units] * cv_scale[pool.muscle[units]]  # cm/s
        A = amp[:, units]  # (C, U')
        F = pool.size[units][None, :] * end_effect_gain(dist[:, units])  # fibre-end waves (0 across segments)
        # leave out pairs too weak to matter (relative to the unit's strongest electrode view)
        strongest = np.maximum(A.max(axis=0, initial=0.0), F.max(axis=0, initial=0.0))
        floor = MIN_RELATIVE_AMPLITUDE * np.maximum(strongest, 1e-300)
        pair_c, pair_u = np.nonzero(((A > floor) & (A > 0)) | ((F > floor) & (F > 0)))
        order = np.lexsort((pair_c, pair_u))
        pair_c, pair_u = pair_c[order], pair_u[order]
        j, alpha = _width_bins(wsp[pair_c, units[pair_u]] / cv[pair_u], widths)  # temporal width (s)
        delay = pool.ied_cm[units[pair_u]] / cv[pair_u] * self.fs  # samples
        d_int = np.floor(delay).astype(np.int64)
        beta = delay - d_int
        a = A[pair_c, pair_u]
        # the fibre-end wave, when the action potential reaches the fibre end: the same instant at
        # every electrode (whole samples: one shared delay keeps them aligned)
        je, gamma = _width_bins(END_EFFECT_WIDTH_CM / cv[pair_u], widths)
        e_int = np.round(pool.half_len_cm[units[pair_u]] / cv[pair_u] * self.fs).astype(np.int64)
        f = F[pair_c, pair_u]
        self._max_delay = int(max(d_int.max(initial=0) + 1, e_int.max(initial=0)))
        # per pair: 8 impulses (width bins j, j+1; the second contact at two samples; the fibre end
        # in its two width bins)
        self._p_sample = np.stack([np.zeros_like(d_int)] * 2 + [d_int] * 2 + [d_int + 1] * 2 + [e_int] * 2, axis=1)
        self._p_col = np.stack([pair_c * J + j, pair_c * J + j + 1] * 3 + [pair_c * J + je, pair_c * J + je + 1],
                               axis=1)
        self._p_w = np.stack([a * (1 - alpha), a * alpha, -a * (1 - alpha) * (1 - beta), -a * alpha * (1 - beta),
                              -a * (1 - alpha) * beta, -a * alpha * beta, f * (1 - gamma), f * gamma], axis=1)
        # keep only the (channel, width) columns some pair reaches, numbered compactly in channel order
        used = np.zeros(C * J, dtype=bool)
        used[self._p_col.ravel()] = True
        cols = np.flatnonzero(used)
        compact = np.full(C * J, -1, dtype=np.int64)
        compact[cols] = np.arange(len(cols))
        self._p_col = compact[self._p_col]
        self._n_cols = len(cols)
        self._col_width = cols % J
        chan = cols // J
        self._group_start = np.flatnonzero(np.diff(np.concatenate([[-1], chan]))) if len(cols) else np.zeros(0, int)
        self._group_chan = chan[self._group_start] if len(cols) else np.zeros(0, int)
        # pairs of each (local) unit: [start, end) into the pair arrays
        counts = np.bincount(pair_u, minlength=len(units))
        self._pair_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self._pair_count = counts
        local = np.full(pool.n_units, -1, dtype=np.int64)
        local[units] = np.arange(len(units))
        samp = np.round(np.asarray(spike_times) * self.fs).astype(np.int64) - self._centre
        self._spike_sample = samp
        self._spike_local = local[np.asarray(spike_units, dtype=np.int64)]
        L = self._basis.shape[0]
        self._tail_len = self._max_delay + L
        self._tail = np.zeros((self._tail_len, C))
        self._next = int(samp.min(initial=0)) if len(samp) else 0
        self._next = min(self._next, 0)
        self._ffts = {}
        if self._next < 0:  # lead-in: spikes before sample 0 only leave their tails
            self._render(self._next, -self._next)

    def _basis_fft(self, nfft: int) -> np.ndarray:
        """The basis wavelets' spectra for every compact column, ``(nfft // 2 + 1, columns)``."""
        if nfft not in self._ffts:
            self._ffts[nfft] = sfft.rfft(self._basis, nfft, axis=0)[:, self._col_width]
        return self._ffts[nfft]

    def _render(self, s0: int, B: int) -> np.ndarray:
        if s0 != self._next:
            raise RuntimeError(f"UnitSignal blocks must be consecutive: expected sample {self._next}, got {s0}")
        self._next = s0 + B
        lo, hi = np.searchsorted(self._spike_sample, [s0, s0 + B])
        nz = B + self._max_delay + 1
        out_len = B + self._tail_len
        if hi > lo:
            su = self._spike_local[lo:hi]
            ss = self._spike_sample[lo:hi] - s0
            cnt = self._pair_count[su]
            spike_of = np.repeat(np.arange(hi - lo), cnt)
            pair = np.repeat(self._pair_start[su] - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt) \
                + np.arange(cnt.sum())
            K = self._n_cols
            idx = (ss[spike_of][:, None] + self._p_sample[pair]) * K + self._p_col[pair]
            Z = np.bincount(idx.ravel(), weights=self._p_w[pair].ravel(), minlength=nz * K)
            Z = Z[:nz * K].reshape(nz, K)
            nfft = sfft.next_fast_len(out_len, real=True)
            Zf = sfft.rfft(Z, nfft, axis=0) * self._basis_fft(nfft)
            Yf = np.zeros((Zf.shape[0], self.C), dtype=Zf.dtype)
            Yf[:, self._group_chan] = np.add.reduceat(Zf, self._group_start, axis=1)
            acc = sfft.irfft(Yf, nfft, axis=0)[:out_len]
        else:
            acc = np.zeros((out_len, self.C))
        acc[:self._tail_len] += self._tail
        out = acc[:B]
        self._tail = acc[B:].copy()
        return out

    def block(self, s0: int, B: int) -> np.ndarray:
        """Samples ``s0 .. s0 + B`` (consecutive calls), ``(B, electrodes)`` microvolts."""
        return self._render(s0, B)
