"""Copy-paste and jitter (intent/vision/augment.py) and the background images
(intent/vision/backgrounds.py): boxes stay consistent with the pixels."""

import numpy as np
import pytest

from intent.vision import augment as A
from intent.vision import masks as MK
from intent.vision.backgrounds import generate_backgrounds, load_backgrounds, random_crop


def scene(h=90, w=160, seed=0):
    """A textured image with two objects (entity codes 3, 4) and a hand (2) at the right edge."""
    rng = np.random.default_rng(seed)
    img = rng.integers(60, 120, (h, w, 3), dtype=np.uint8)
    ent = np.zeros((h, w), np.uint8)
    ent[20:50, 30:45] = 3
    img[20:50, 30:45] = (220, 40, 40)
    yy, xx = np.mgrid[0:h, 0:w]
    disk = (yy - 60) ** 2 + (xx - 90) ** 2 <= 10 ** 2
    ent[disk] = 4
    img[disk] = (40, 200, 60)
    ent[55:90, 140:160] = 2
    img[55:90, 140:160] = (200, 200, 200)
    return img, ent


def boxes_of(ent, codes):
    out = []
    for c in codes:
        vv, uu = np.nonzero(ent == c)
        out.append([uu.min(), vv.min(), uu.max() + 1, vv.max() + 1])
    return np.asarray(out, float)


def test_refine_mask_keeps_the_mask_and_stays_in_the_box():
    img, ent = scene()
    m = ent == 3
    r = MK.refine_mask(img, m)
    assert r[m].all()  # the mask is definite foreground
    assert not r[:, :28].any() and not r[:18].any() and not r[52:].any()  # outside the box: background
    assert MK.refine_mask(img, np.zeros_like(m)).sum() == 0
    fg = MK.foreground_mask(img, ent, dilate=1)
    assert fg[ent >= 2].all() and fg.sum() <= (ent >= 2).sum() + 400


def test_paste_blends_in_place():
    img, ent = scene()
    fg = MK.foreground_mask(img, ent, refine=False, dilate=1)
    bg = np.full_like(img, 30)
    bg[:, :, 2] = 160
    out = A.paste(img, fg, bg)
    assert out.shape == img.shape and out.dtype == np.uint8
    vv, uu = np.nonzero(fg)
    outside = np.ones(fg.shape, bool)
    outside[vv.min(): vv.max() + 1, uu.min(): uu.max() + 1] = False
    np.testing.assert_array_equal(out[outside], bg[outside])  # only the foreground region changes
    # the pasted objects are where they were: strong edges at the red box's left border
    grad = np.abs(np.diff(out.astype(int), axis=1)).sum(2)
    assert grad[25:45, 29].mean() > 5 * np.median(grad[:15, :25])
    assert np.array_equal(A.paste(img, np.zeros_like(fg), bg), bg)


def test_geometric_keeps_boxes_consistent_with_the_warped_masks():
    img, ent = scene()
    boxes = boxes_of(ent, (3, 4))
    for seed in range(12):
        rng = np.random.default_rng(seed)
        out, b, vis, M = A.geometric(img, boxes, rng, scale=(0.7, 1.3), translate=0.15)
        warped = A.warp_mask(ent, M)
        for k, code in enumerate((3, 4)):
            if vis[k] < 0.999:
                continue
            got = boxes_of(warped, [code])[0]
            np.testing.assert_allclose(b[k], got, atol=1.01)  # nearest-neighbour resampling: 1 px
        assert np.all(b[:, 0] >= 0) and np.all(b[:, 2] <= img.shape[1])
    # a flip mirrors the boxes exactly
    M = np.array([[-1.0, 0.0, 160.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(A.transform_boxes(boxes[:1], M), [[160 - 45, 20, 160 - 30, 50]])
    assert np.array_equal(A.warp_mask(ent, M), ent[:, ::-1])


def test_photometric_randomises_hue_over_the_full_circle():
    import cv2

    img = np.zeros((8, 8, 3), np.uint8)
    img[:] = (200, 30, 30)
    hues = []
    rng = np.random.default_rng(0)
    for _ in range(200):
        out = A.photometric(img, rng, hue=1.0, saturation=1.0, exposure=1.0, noise=0.0, blur=0.0)
        hues.append(cv2.cvtColor(out, cv2.COLOR_RGB2HSV)[0, 0, 0])
    hist = np.histogram(hues, bins=6, range=(0, 180))[0]
    assert (hist > 10).all()  # every sixth of the circle is reached
    same = A.photometric(img, rng, hue=0.0, saturation=1.0, exposure=1.0, noise=0.0, blur=0.0)
    np.testing.assert_array_equal(same, img)


def test_augmenter_end_to_end(tmp_path):
    img, ent = scene()
    boxes = boxes_of(ent, (3, 4))
    fg = MK.foreground_mask(img, ent)
    generate_backgrounds(tmp_path, 3, size=(200, 120), seed=1)
    bgs = load_backgrounds(tmp_path, (160, 90))
    aug = A.Augmenter(A.AugmentConfig(paste=1.0), bgs)
    for seed in range(6):
        out, b, lab, ign = aug(img, fg, boxes, np.array([5, 8]), np.random.default_rng(seed))
        assert out.shape == img.shape and len(b) == len(lab) == len(ign)
        assert set(lab) <= {5, 8}
        assert np.all(b[:, 2] > b[:, 0]) and np.all(b[:, 3] > b[:, 1])
    # a box pushed mostly out of the image is flagged ignore
    out, b, lab, ign = A.Augmenter(A.AugmentConfig(paste=0.0, translate=0.0, scale=(1, 1), flip=False))(
        img, None, np.array([[150.0, 10, 175, 30]]), np.array([3]), np.random.default_rng(0))
    assert ign.tolist() == [True]


def test_backgrounds_generate_load_and_crop(tmp_path):
    paths = generate_backgrounds(tmp_path / "bg", 4, size=(120, 80), seed=2)
    assert len(paths) == 4 and all(p.exists() for p in paths)
    again = generate_backgrounds(tmp_path / "bg", 4, size=(120, 80), seed=2)
    assert [p.stat().st_mtime_ns for p in again] == [p.stat().st_mtime_ns for p in paths]  # cached
    ims = load_backgrounds(tmp_path / "bg", (64, 40))
    assert len(ims) == 4 and all(im.shape[0] >= 40 and im.shape[1] >= 64 and im.dtype == np.uint8 for im in ims)
    assert np.std(ims[0]) > 5  # not flat
    crop = random_crop(np.random.default_rng(0), ims, (64, 40))
    assert crop.shape == (40, 64, 3)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no readable images"):
        load_backgrounds(tmp_path / "empty", (64, 40))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_backgrounds(tmp_path / "nope", (64, 40))
