#!/usr/bin/env python3
"""Contact sheet of egocentric views from the head-mounted world camera (99 x 53 deg FOV).

One row per object.  The first six tiles show the object at rest in each grid cell P0..P5 (the
first instant of clockwise trial t1..t6, whose start cells are P0..P5: hand at rest, head turned
towards the object; the hand rests at the right).  The next four tiles are frames of one physical trial of the object
(clockwise trial t<row % 6 + 1>, the prosthesis commanded with the object's own grasp by a
perfect decoder), grabbed at the motion's events:

  reach_onset      the hand starts to move
  grasp_onset      the hand arrives at the object and starts to close (it occludes the object)
  lift+0.3s        0.3 s after the lift began: the object is carried in the hand
  placed           the object is set down in the destination cell

Each tile is labelled "object | cell | phase" ("P0>P1" for a trial from P0 to P1); with
--overlay it also shows the object's bounding box from the segmentation (green) and the
projection of its footprint centre (red cross), a quick visual check of sim.render.

Object colours are the trial's random colours (as the protocol draws them).  Writes, atomically:
  DIR/views.png    the contact sheet
  DIR/views.json   run metadata, and per tile: object, cell, phase, physics step, trial outcome,
                   object box and pixel count from the segmentation

Each object gets its own compiled scene and one renderer for all its tiles.  Rendering is
offscreen: MUJOCO_GL=egl by default (Mesa's software rasteriser without a GPU), or osmesa.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Dict, List

import _common  # noqa: F401  (sets up paths and the GL backend)
from intent.fileio import atomic_write_bytes, run_metadata, write_json

PHASES = (("reach_onset", "reach_onset", 0.0), ("grasp_onset", "grasp_onset", 0.0),
          ("lift+0.3s", "lift_onset", 0.3), ("placed", "placed", 0.0))
LABEL_H = 14  # px, label strip above each tile


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder (created if needed)")
    p.add_argument("--width", type=int, default=224,
                   help="tile width in pixels; height is width * 9/16 (the camera's 16:9) (default 224)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the synthetic subject, trial noise and colours (default 0)")
    p.add_argument("--subject", type=int, default=0, help="synthetic subject index (default 0)")
    p.add_argument("--objects", nargs="*", default=None,
                   help="object names (default: the first object of each grasp label in the catalog, "
                        "at most --max-objects)")
    p.add_argument("--max-objects", type=int, default=8, help="row limit for the default object choice (default 8)")
    p.add_argument("--overlay", action="store_true",
                   help="draw the object's segmentation box and projected footprint centre")
    p.add_argument("--catalog", default=None, help="object catalog JSON (default assets/mjcf/objects.json)")
    return p.parse_args(argv)


def default_objects(catalog, limit: int):
    seen, out = set(), []
    for spec in catalog:
        if spec.label not in seen:
            seen.add(spec.label)
            out.append(spec)
    return out[: max(1, limit)]


def label_tile(img, text: str):
    import cv2
    import numpy as np

    strip = np.full((LABEL_H, img.shape[1], 3), 24, np.uint8)
    scale = 0.34 if img.shape[1] >= 160 else 0.28
    cv2.putText(strip, text, (3, LABEL_H - 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (235, 235, 235), 1, cv2.LINE_AA)
    return np.vstack([strip, img])


def overlay(img, box, uv):
    import cv2

    img = img.copy()
    if box is not None:
        x0, y0, x1, y1 = box
        cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), (0, 220, 0), 1)
    if uv is not None:
        u, v = int(round(uv[0])), int(round(uv[1]))
        cv2.drawMarker(img, (u, v), (255, 40, 40), cv2.MARKER_CROSS, 7, 1)
    return img


def contact_sheet(objects, width: int = 224, seed: int = 0, subject: int = 0, draw_overlay: bool = False,
                  progress: bool = False):
    """Render the contact sheet of ``objects`` (catalog specs, one row each; see the module doc).

    Returns ``(sheet, tiles, size)``: the sheet as an RGB uint8 array (title strip included),
    the per-tile metadata, and the tile size ``(width, height)`` in pixels.
    """
    import cv2
    import numpy as np
    from tqdm import tqdm

    from sim import protocol
    from sim.protocol import Subject
    from sim.render import Renderer, object_boxes
    from sim.scene import Scene
    from sim.trial import oracle_commands, run_trial, setup_trial, start_trial

    if not 32 <= width <= 1280:
        raise ValueError(f"tile width must be in 32..1280 px, got {width}")
    subj = Subject.from_seed(seed, subject)
    tiles_meta: List[Dict] = []
    rows = []
    size = None

    def grab(spec, cell_text: str, phase: str, step: int, outcome=None):
        fr = renderer.render(rgb=True, segmentation=True)
        box = object_boxes(fr.segmentation, renderer.labels, names=[spec.name]).get(spec.name)
        pos, _ = scene.object_pose(spec.name)
        proj = renderer.project(pos)
        img = fr.rgb
        if draw_overlay:
            img = overlay(img, box.box if box else None, proj.uv[0] if proj.in_view[0] else None)
        tiles_meta.append(dict(object=spec.name, cell=cell_text, phase=phase, step=int(step),
                               box=list(box.box) if box else None, pixels=box.pixels if box else 0,
                               outcome=outcome))
        return label_tile(img, f"{spec.name} | {cell_text} | {phase}")

    for row, spec in enumerate(tqdm(objects, desc="views", unit="obj", disable=not progress)):
        # a scene per object (compiled once; its renderer serves all of the object's frames)
        scene = Scene([spec])
        renderer = Renderer(scene, width=width)
        tiles = []
        for trial in range(protocol.TRIALS_PER_OBJECT):
            setup = setup_trial(scene.preshapes, spec, "cw", trial, subj, seed)
            start_trial(scene, setup)
            tiles.append(grab(spec, protocol.CELL_NAMES[setup.start_cell], "rest", 0))
        setup = setup_trial(scene.preshapes, spec, "cw", row % protocol.TRIALS_PER_OBJECT, subj, seed)
        mo = setup.motion
        wanted = {mo.step_of(ev) + int(round(dt_s / mo.dt)): name for name, ev, dt_s in PHASES}
        frames: Dict[str, tuple] = {}
        cell_text = f"{protocol.CELL_NAMES[setup.start_cell]}>{protocol.CELL_NAMES[setup.dest_cell]}"

        def on_step(k: int) -> None:
            if k in wanted:
                frames[wanted[k]] = (k, renderer.render(rgb=True, segmentation=True))

        outcome, _ = run_trial(scene, setup, oracle_commands(mo, spec.label), on_step=on_step)
        for name, _, _ in PHASES:
            k, fr = frames[name]
            box = object_boxes(fr.segmentation, renderer.labels, names=[spec.name]).get(spec.name)
            img = fr.rgb
            if draw_overlay:
                img = overlay(img, box.box if box else None, None)
            tiles_meta.append(dict(object=spec.name, cell=cell_text, phase=name, step=int(k),
                                   box=list(box.box) if box else None, pixels=box.pixels if box else 0,
                                   outcome=outcome.reason))
            tiles.append(label_tile(img, f"{spec.name} | {cell_text} | {name}"))
        rows.append(np.hstack([np.pad(t, ((1, 1), (1, 1), (0, 0))) for t in tiles]))
        if not progress:
            print(f"{spec.name}: trial {cell_text} {outcome.reason}", file=sys.stderr)
        size = (renderer.width, renderer.height)
        renderer.close()

    sheet = np.vstack(rows)
    title = np.full((20, sheet.shape[1], 3), 0, np.uint8)
    cv2.putText(title, f"graspfusion world_cam views: seed {seed}, subject {subject}, "
                f"{size[0]}x{size[1]} px tiles; columns P0..P5 at rest, then one trial's phases",
                (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return np.vstack([title, sheet]), tiles_meta, size


def write_png(path, rgb) -> Path:
    """Write an RGB uint8 image as PNG, atomically."""
    import cv2

    ok, png = cv2.imencode(".png", rgb[:, :, ::-1])
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    return atomic_write_bytes(path, png.tobytes())


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.width < 32 or args.width > 1280:
        raise SystemExit("render_views: --width must be in 32..1280")
    from sim.catalog import Catalog

    catalog = Catalog(args.catalog)
    try:
        objects = catalog.select(args.objects) if args.objects else default_objects(catalog, args.max_objects)
    except KeyError as e:
        raise SystemExit(f"render_views: {e.args[0]}")
    sheet, tiles_meta, size = contact_sheet(objects, args.width, args.seed, args.subject, args.overlay)
    out = Path(args.out)
    write_png(out / "views.png", sheet)
    write_json(out / "views.json", dict(meta=run_metadata(args), width=size[0], height=size[1],
                                        objects=[o.name for o in objects], tiles=tiles_meta))
    print(f"wrote {out / 'views.png'} ({sheet.shape[1]}x{sheet.shape[0]} px, {len(tiles_meta)} tiles)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
