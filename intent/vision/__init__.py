"""Vision and gaze decoding: gaze import, copy-paste augmentation, the grasp-type detector, gaze
selection of the object of interest (paper section 4, DESIGN.md section 6).

Nothing here imports ``sim`` or ``envs``: the detector and the gaze selection run on replayed or
real recordings.  Modules, bottom to top::

    gaze_io      gaze samples in normalised image coordinates; Pupil Capture/Player import/export
    boxes        box helpers: IoU, non-maximum suppression
    metrics      average precision (all-point interpolation), mAP@0.5, accuracy per phase
    dataset      rendered frames with boxes, labels and foreground masks on disk (one .npz)
    backgrounds  procedural indoor-like background images, cached to a folder; loading a folder
    masks        foreground masks for copy-paste: segmentation refined with GrabCut, dilated
    augment      copy-paste (Poisson blending), photometric/geometric jitter
    detector     compact single-stage detector in plain torch; checkpoints; inference
    evidence     the box nearest the gaze is the object of interest -> vision evidence
    train        training loop and evaluation used by scripts/train_vision.py
"""
