"""Example-trial videos of the protocol run (MP4 through OpenCV): the head-camera frames the
decoder policy saw, with the gaze point, the selected box and its label, and under them strips
of the EMG, vision and fused probabilities of the trial's label, the decoded phase and the hand
commands as they were issued.  One video frame per camera frame (the vision rate)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List

import numpy as np

from intent.fileio import atomic_path
from intent.fusion import emg_label_probs
from intent.taxonomy import GRASP_NAMES, PHASES
from intent.vision.gaze_io import norm_to_image

STRIP_H = 150
TRACES = (("EMG", (230, 120, 30)), ("vision", (40, 170, 40)), ("fused", (40, 40, 220)))  # BGR
STATE_COLORS = ((120, 120, 120), (0, 170, 255), (0, 0, 220), (200, 120, 0))  # rest, reach, grasp, return (BGR)


class ExampleVideo:
    """Collects frames through :meth:`add` (a ``run_closed_loop`` frame sink) and writes the MP4
    on :meth:`close`."""

    def __init__(self, path: Path, cfg, key) -> None:
        self.path = Path(path)
        self.cfg = cfg
        self.key = key
        self.frames: List[np.ndarray] = []
        self.hist: List[Dict[str, Any]] = []
        self.cmds: List[Any] = []
        self.fps = 1.0 / (0.032 * cfg.vision_every)

    def add(self, obs, policy, cmds) -> None:
        import cv2

        self.cmds += list(cmds)
        log = policy.log.rows
        label = getattr(self, "_label", None)
        if label is None:
            label = self._label = self._true_label()
        if log["decided"] and log["decided"][-1]:
            emg = emg_label_probs(log["emg"][-1])[label - 1]
            vis = float(np.asarray(log["vision"][-1])[label - 1])
            fused = float(np.asarray(policy.log.fused[policy.drive][-1])[label - 1])
            self.hist.append({"t": obs.t1, "EMG": float(emg), "vision": vis, "fused": fused,
                              "state": log["state"][-1], "phase": int(np.argmax(log["phase"][-1]))})
        if obs.frame is None:
            return
        img = cv2.cvtColor(obs.frame, cv2.COLOR_RGB2BGR)
        h, w = img.shape[:2]
        ev = getattr(policy, "last_frame_evidence", {}).get(policy.selection)
        if ev is not None and ev.box is not None:
            x0, y0, x1, y1 = np.round(ev.box).astype(int)
            cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), (0, 230, 255), 2)
            cv2.putText(img, f"{GRASP_NAMES[ev.label]} {ev.probs.max():.2f}", (x0, max(12, y0 - 4)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 230, 255), 1, cv2.LINE_AA)
        if len(obs.gaze_t):
            X, Y = norm_to_image(obs.gaze_xy[-1], w, h)
            ok = obs.gaze_confidence[-1] >= 0.6
            if np.isfinite(X) and np.isfinite(Y):
                cv2.drawMarker(img, (int(X), int(Y)), (0, 0, 255) if ok else (128, 128, 128), cv2.MARKER_CROSS, 16, 2)
        ctl = policy.controller
        txt = (f"t {obs.t1:4.2f} s  state {ctl.state}  preshape {GRASP_NAMES[ctl.label] if ctl.label else '-'}  "
               f"true {GRASP_NAMES[label]}")
        cv2.rectangle(img, (0, 0), (w, 16), (0, 0, 0), -1)
        cv2.putText(img, txt, (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        self.frames.append(np.vstack([img, self._strip(w)]))

    def _true_label(self) -> int:
        from sim.catalog import Catalog

        return int(Catalog()[self.key.object_name].label)

    def _strip(self, w: int) -> np.ndarray:
        import cv2

        s = np.full((STRIP_H, w, 3), 255, np.uint8)
        T = 4.0
        top, bot = 18, STRIP_H - 22

        def x_of(t: float) -> int:
            return int(round(4 + (w - 8) * min(max(t / T, 0.0), 1.0)))

        def y_of(p: float) -> int:
            return int(round(bot - (bot - top) * p))

        cv2.line(s, (4, y_of(0.5)), (w - 4, y_of(0.5)), (220, 220, 220), 1)
        for h in self.hist:
            cv2.line(s, (x_of(h["t"]), bot + 4), (x_of(h["t"]), bot + 12), STATE_COLORS[h["state"]], 2)
        for name, col in TRACES:
            pts = np.array([[x_of(h["t"]), y_of(h[name])] for h in self.hist], np.int32)
            if len(pts) > 1:
                cv2.polylines(s, [pts], False, col, 1, cv2.LINE_AA)
        for c in self.cmds:
            x = x_of(c.t)
            cv2.line(s, (x, top), (x, bot), (0, 0, 0), 1)
            cv2.putText(s, c.cmd, (x + 2, top + 8), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (0, 0, 0), 1, cv2.LINE_AA)
        y = 12
        x = 4
        for name, col in TRACES:
            cv2.putText(s, f"P({name})", (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.35, col, 1, cv2.LINE_AA)
            x += 70
        cv2.putText(s, "of the true label; bar: controller state " + "/".join(PHASES), (x, y),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.3, (80, 80, 80), 1, cv2.LINE_AA)
        if self.hist:
            ph = PHASES[self.hist[-1]["phase"]]
            cv2.putText(s, f"decoded phase: {ph}", (4, STRIP_H - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1,
                        cv2.LINE_AA)
        return s

    def close(self, result=None) -> Dict[str, Any]:
        import cv2

        if not self.frames:
            return {"file": None, "frames": 0, "fps": self.fps}
        h, w = self.frames[0].shape[:2]
        with atomic_path(self.path, suffix=".mp4") as tmp:
            vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not vw.isOpened():
                raise RuntimeError(f"{self.path}: OpenCV cannot write MP4 (mp4v) here")
            for f in self.frames:
                vw.write(f)
            vw.release()
        return {"file": self.path.name, "frames": len(self.frames), "fps": self.fps}
