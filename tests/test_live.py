"""Live streams (envs/live.py): a session published over Lab Streaming Layer on this machine,
decoded live, gives the offline decoder's decisions; the latency is measured and reported."""

import threading
import uuid

import numpy as np
import pytest

import pylsl  # noqa: E402  (in the test extra)

from envs.decoders import DecoderSettings, train_on_session  # noqa: E402
from envs.live import LiveDecoder, publish_session, run_live_decoder, session_clock  # noqa: E402
from envs.synthetic_sessions import synthesize_session  # noqa: E402
from intent.emg.classifier import ForestParams  # noqa: E402
from intent.emg.stream import decode_offline  # noqa: E402


@pytest.fixture(scope="module")
def session_and_model():
    s = synthesize_session(2, 0, "cw", ["die"])
    model = train_on_session(s, DecoderSettings(forest=ForestParams(n_estimators=5, max_depth=10)), seed=0)
    return s, model


def test_session_clock_shortens_gaps():
    t = np.array([5.0, 5.5, 6.0, 16.0, 16.5])
    np.testing.assert_allclose(session_clock(t, None), [0, 0.5, 1.0, 11.0, 11.5])
    np.testing.assert_allclose(session_clock(t, 1.0), [0, 0.5, 1.0, 2.0, 2.5])


def test_live_decoding_equals_offline(session_and_model):
    s, model = session_and_model
    live = s.subset([0, 1])  # 8 s of EMG, gaze and events, back to back
    prefix = f"gftest_{uuid.uuid4().hex[:8]}"
    got, errors = [], []

    def publish():
        try:
            publish_session(live, speed=4.0, prefix=prefix, wait_for_consumers_s=10.0)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    stats = run_live_decoder(model, "missing_aware", emg_name=f"{prefix}_emg", resolve_timeout_s=10.0,
                             idle_timeout_s=1.5, on_decision=got.append)
    th.join(timeout=20)
    assert not errors and not th.is_alive()
    assert stats.samples == len(live.emg)  # every sample arrived, once
    # the offline pipeline on the same samples: one decision per 32 ms window
    ends, _, g_off, p_off = decode_offline(model, live.emg)
    assert stats.decisions == len(ends) == len(got)
    np.testing.assert_allclose(np.array([d.gesture for d in got]), g_off, atol=1e-9)
    np.testing.assert_allclose(np.array([d.phase for d in got]), p_off, atol=1e-9)
    # fusion and controller: the same decisions as one offline pass of the live decoder
    ref = LiveDecoder(model, "missing_aware").push(live.emg, live.emg_t - live.emg_t[0])
    assert [(d.state, d.preshape, d.command) for d in got] == [(d.state, d.preshape, d.command) for d in ref]
    np.testing.assert_allclose(np.array([d.fused for d in got]), np.array([d.fused for d in ref]), atol=1e-9)
    # decision stamps are the stamps of the windows' last samples (the recording's spacing)
    dt = np.diff([d.t for d in got])
    np.testing.assert_allclose(dt, np.diff(ends) / s.fs, atol=1e-6)
    summ = stats.summary()
    assert summ["latency_ms"]["n"] == stats.decisions and summ["latency_ms"]["p99"] >= summ["latency_ms"]["p50"] > 0


def test_live_decoder_rejects_a_stream_it_cannot_decode(session_and_model):
    s, model = session_and_model
    info = pylsl.StreamInfo(f"gfbad_{uuid.uuid4().hex[:8]}", "EMG", 3, s.fs, pylsl.cf_double64, "bad")
    outlet = pylsl.StreamOutlet(info)  # noqa: F841  (kept alive while resolving)
    with pytest.raises(ValueError, match="has 3 channels, the model 12"):
        run_live_decoder(model, emg_name=info.name(), resolve_timeout_s=5.0)
    with pytest.raises(RuntimeError, match="no EMG stream"):
        run_live_decoder(model, emg_name="gf_nobody_publishes_this", resolve_timeout_s=0.5)


def _scripts_over_lsl(tmp_path, session, model, prefix, decode_args, speed, wait):
    """stream_session.py in its own process publishes ``session``; live_decode.py (in a thread
    here) decodes it with ``model`` and ``decode_args``; this test receives the decisions over
    LSL as a third party.  Returns (decision rows, live_decode's JSON report)."""
    import json
    import subprocess
    import sys

    from test_emg_dataset import SCRIPTS, load_script

    from intent.emg.classifier import save_model
    from intent.sessions import write_session

    session_file = write_session(tmp_path / "s.npz", session)
    save_model(model, tmp_path / "m.skops")
    got = {}

    def decode():
        got["rc"] = load_script("live_decode").main(
            ["--model", str(tmp_path / "m.skops"), "--emg-name", f"{prefix}_emg", "--idle-timeout", "1.5",
             "--wait-for-subscriber", str(wait), "--json", str(tmp_path / "live.json"), *decode_args])

    th = threading.Thread(target=decode, daemon=True)
    th.start()
    pub = subprocess.Popen([sys.executable, str(SCRIPTS / "stream_session.py"), str(session_file), "--speed",
                            str(speed), "--prefix", prefix, "--wait", str(wait)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    decisions = pylsl.resolve_byprop("name", "graspfusion_decisions", timeout=wait)
    assert decisions, "live_decode published no decision stream"
    inlet = pylsl.StreamInlet(decisions[0])
    inlet.open_stream(timeout=5)
    rows = []
    while th.is_alive() or inlet.samples_available():
        chunk, _ = inlet.pull_chunk(timeout=0.2)
        rows += chunk
    out, err = pub.communicate(timeout=60)
    assert pub.returncode == 0, err.decode()
    assert got["rc"] == 0
    return np.array(rows), json.loads((tmp_path / "live.json").read_text())


def test_stream_and_live_decode_scripts(session_and_model, tmp_path):
    """The two scripts as a user runs them: stream_session.py in its own process publishes a
    session file, live_decode.py decodes it and publishes decisions, which a third party
    (this test) receives over LSL and compares with the offline decoder."""
    s, model = session_and_model
    live = s.subset([0])
    rows, report = _scripts_over_lsl(tmp_path, live, model, f"gfcli_{uuid.uuid4().hex[:8]}", ["--no-vision"],
                                     speed=4, wait=15)
    ends, _, g_off, p_off = decode_offline(model, live.emg)
    assert report["decisions"] == len(ends) and report["emg_samples"] == len(live.emg)
    assert report["latency_ms"]["n"] == len(ends) and report["latency_ms"]["p99"] is not None
    assert len(rows) == len(ends)  # subscribed before the decoding started: every decision arrives
    np.testing.assert_allclose(rows[:, :14], g_off, atol=1e-9)
    np.testing.assert_allclose(rows[:, 14:18], p_off, atol=1e-9)


# --- the head camera: frames and gaze streamed with the EMG ----------------------------------------

@pytest.fixture(scope="module")
def camera_session():
    """Two trials of a session with the head camera's frames (the scripted grasp), a small model
    and the committed detector."""
    from envs.protocol_run import DEFAULT_DETECTOR
    from intent.vision.detector import Detector

    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the live decoder's detector runs (2 threads on a busy 2-core box: 10x slower)
    s = synthesize_session(2, 0, "cw", ["die"], frames=True)
    model = train_on_session(s, DecoderSettings(forest=ForestParams(n_estimators=5, max_depth=10)), seed=0)
    yield s.subset([0, 1]), model, Detector.load(DEFAULT_DETECTOR)
    torch.set_num_threads(threads)


def test_synthetic_frames_are_the_head_camera_of_the_scripted_trials(camera_session, session_and_model):
    from envs.live import decode_image

    s, _, _ = camera_session
    plain = session_and_model[0].subset([0, 1])
    np.testing.assert_array_equal(s.emg, plain.emg)  # frames change nothing else
    np.testing.assert_array_equal(s.gaze_xy, plain.gaze_xy)
    for tr in s.trials:
        f = s.frame_t[(s.frame_t >= tr.t_start) & (s.frame_t < tr.t_end)]
        # every second 32 ms control step, from the first step's end, through the whole trial
        np.testing.assert_allclose(np.diff(f), 0.064, atol=1e-9)
        assert f[0] == pytest.approx(tr.t_start + 0.032) and tr.t_end - f[-1] <= 0.064 + 1e-9
    first, mid = decode_image(s.frame(0)), decode_image(s.frame(s.n_frames // 4))
    assert first.shape == (270, 480, 3) and first.dtype == np.uint8
    assert np.abs(first.astype(int) - mid).mean() > 1.0  # the arm has moved into view


def _expected_vision(s, detector, t):
    """Independent of envs.live: the evidence of the latest frame stamped <= t - 30 ms, with the
    gaze sample latest at or before it, None when older than 0.25 s or absent."""
    from envs.live import decode_image
    from envs.policy import SELECTIONS
    from intent.vision.evidence import evidence_from_detections

    i = int(np.searchsorted(s.frame_t, t - 0.030 + 1e-12, side="right")) - 1
    if i < 0 or t - s.frame_t[i] > 0.25 + 1e-12:
        return None
    j = int(np.searchsorted(s.gaze_t, s.frame_t[i], side="right")) - 1
    img = decode_image(s.frame(i))
    return evidence_from_detections(detector.detect(img), s.gaze_xy[j], s.gaze_confidence[j], (480, 270),
                                    SELECTIONS["paper"])


def test_offline_pass_selects_the_due_frame_with_its_gaze(camera_session):
    from envs.live import decode_session

    s, model, detector = camera_session
    ref = decode_session(s, model, detector=detector)
    t0 = s.emg_t[0]
    seen = 0
    for d in ref[::7]:
        ev = _expected_vision(s, detector, d.t + t0)
        assert d.vision_missing == (ev is None or ev.missing)
        if ev is not None:
            np.testing.assert_allclose(d.vision, ev.probs, atol=1e-9)
            seen += not ev.missing
    assert seen > 5
    # between the two trials the camera is silent: vision goes missing within 0.25 s
    gap = [d for d in ref if s.trials[0].t_end + 0.3 < d.t + t0 < s.trials[1].t_start]
    assert all(d.vision_missing for d in gap)


def test_live_vision_equals_the_offline_pass(camera_session):
    from envs.live import decode_session

    s, model, detector = camera_session
    prefix = f"gfcam_{uuid.uuid4().hex[:8]}"
    got, errors = [], []

    def publish():
        try:
            publish_session(s, speed=2.0, prefix=prefix, wait_for_consumers_s=10.0, max_gap_s=1.0)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    stats = run_live_decoder(model, "missing_aware", emg_name=f"{prefix}_emg", idle_timeout_s=1.5,
                             on_decision=got.append, detector=detector, vision_sync="wait")
    th.join(timeout=30)
    assert not errors and not th.is_alive()
    assert stats.vision and (stats.frames, stats.gaze_samples) == (s.n_frames, len(s.gaze_t))
    ref = decode_session(s, model, detector=detector, max_gap_s=1.0)
    assert len(got) == len(ref) == stats.decisions
    for name in ("gesture", "phase", "vision", "fused"):
        np.testing.assert_allclose(np.array([getattr(d, name) for d in got]),
                                   np.array([getattr(d, name) for d in ref]), atol=1e-9, err_msg=name)
    assert [(d.vision_missing, d.state, d.preshape, d.command) for d in got] == \
        [(d.vision_missing, d.state, d.preshape, d.command) for d in ref]
    assert sum(not d.vision_missing for d in got) > len(got) // 3  # vision really took part


class _SlowDetector:
    """Detections of a real detector, after a wait this test controls."""

    def __init__(self, detector, gate):
        self.detector, self.gate = detector, gate

    def detect(self, image):
        self.gate.wait(10)
        return self.detector.detect(image)


def test_live_vision_latest_never_waits_and_wait_does(camera_session):
    from envs.live import LiveVision

    s, _, detector = camera_session
    gate = threading.Event()
    gate.set()  # let the warm-up call through
    for sync in ("latest", "wait"):
        v = LiveVision(_SlowDetector(detector, gate), sync=sync)
        gate.clear()
        v.push_gaze(s.gaze_xy, s.gaze_confidence, s.gaze_t)
        v.push_frame(s.frame(3), s.frame_t[3])
        t = s.frame_t[3] + 0.05
        if sync == "latest":
            assert v.at(t) is None and v.late == 1  # went ahead: the frame is still being detected
            gate.set()
            v._pending[0][1].result()
            assert v.at(t + 0.001) is not None  # counts from the next decision
        else:
            threading.Timer(0.2, gate.set).start()
            assert v.at(t) is not None and len(v.wait_ms) == 1 and v.wait_ms[0] >= 100
        v.close()


def test_live_vision_drops_bad_and_old_frames_and_ages_evidence(camera_session):
    from envs.live import LiveVision

    s, _, detector = camera_session
    v = LiveVision(detector, executor=None)
    v.push_gaze(s.gaze_xy, s.gaze_confidence, s.gaze_t)
    v.push_frame(s.frame(5), s.frame_t[5])
    v.push_frame(s.frame(4), s.frame_t[4])  # older than the last: dropped
    v.push_frame(b"not an image", s.frame_t[6])  # undecodable: dropped when due, evidence stays frame 5's
    assert v.frames_dropped == 1
    assert v.at(s.frame_t[5] + 0.029) is None  # not due before the detector's 30 ms
    ev = v.at(s.frame_t[6] + 0.031)
    assert ev is not None and v.frames_dropped == 2 and v._current[0] == s.frame_t[5]
    assert v.at(s.frame_t[5] + 0.26) is None  # older than 0.25 s: no evidence
    with pytest.raises(ValueError, match="sync must be one of"):
        LiveVision(detector, sync="eventually")
    with pytest.raises(ValueError, match="needs the detector as a checkpoint path"):
        LiveVision(detector, executor="process")


def test_stream_and_live_decode_scripts_with_the_head_camera(camera_session, tmp_path):
    """stream_session.py (its own process) publishes a session with frames; live_decode.py runs
    the detector in a process of its own and waits for due frames: its decisions, received here
    over LSL, equal the offline pass."""
    from envs.live import DECISION_CHANNELS, decode_session

    s, model, detector = camera_session
    one = s.subset([0])
    prefix = f"gfcamcli_{uuid.uuid4().hex[:8]}"
    rows, report = _scripts_over_lsl(tmp_path, one, model, prefix,
                                     ["--frames-name", f"{prefix}_frames", "--gaze-name", f"{prefix}_gaze",
                                      "--vision-sync", "wait"], speed=2, wait=30)
    assert report["vision"] and report["frames"] == one.n_frames and report["frames_dropped"] == 0
    ref = np.array([d.sample() for d in decode_session(one, model, detector=detector)])
    assert rows.shape == ref.shape and rows.shape[1] == len(DECISION_CHANNELS)
    np.testing.assert_allclose(rows, ref, atol=1e-6)
    assert (rows[:, DECISION_CHANNELS.index("vision_missing")] == 0).sum() > len(rows) // 3
