"""Static transfer: dense features recover a known pixel under a synthetic warp; crop geometry; snapping."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.affordance.static import dense_view, match_pixel, nearest_mask_pixel
from afford_studio.perception.features import DenseFeaturizer, make_crop


def textured_object(h=480, w=640, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 200, np.uint8)
    mask = np.zeros((h, w), np.uint8)
    cv2.rectangle(mask, (180, 100), (470, 400), 255, -1)
    obj = np.zeros((h, w, 3), np.uint8)
    obj[:] = (120, 90, 60)
    for _ in range(60):  # blobs, bars and text: structure at several scales
        c = tuple(int(x) for x in rng.integers(0, 255, 3))
        p = (int(rng.integers(180, 470)), int(rng.integers(100, 400)))
        if rng.random() < 0.5:
            cv2.circle(obj, p, int(rng.integers(4, 25)), c, -1)
        else:
            q = (p[0] + int(rng.integers(-40, 40)), p[1] + int(rng.integers(-40, 40)))
            cv2.line(obj, p, q, c, int(rng.integers(2, 7)))
    cv2.putText(obj, "AFFORD", (220, 260), cv2.FONT_HERSHEY_SIMPLEX, 1.6, (250, 250, 250), 4)
    img = np.where(mask[..., None] > 0, obj, img)
    return img, mask


def warp(img, mask, angle=8.0, scale=0.9, shift=(25, -15)):
    import cv2

    h, w = mask.shape
    A = cv2.getRotationMatrix2D((w / 2, h / 2), angle, scale)
    A[:, 2] += shift
    wi = cv2.warpAffine(img, A, (w, h), flags=cv2.INTER_LINEAR, borderValue=(200, 200, 200))
    wm = cv2.warpAffine(mask, A, (w, h), flags=cv2.INTER_NEAREST)
    return wi, wm, A


@pytest.fixture(scope="module")
def featurizer():
    return DenseFeaturizer()


def test_crop_round_trip():
    img = np.zeros((100, 200, 3), np.uint8)
    m = np.zeros((100, 200), bool)
    m[20:60, 50:150] = True
    out, crop = make_crop(img, m, size=64)
    assert out.shape == (64, 64, 3)
    uv = np.array([[50.0, 20.0], [149.0, 59.0], [100.0, 40.0]])
    np.testing.assert_allclose(crop.to_image(crop.to_crop(uv)), uv, atol=1e-9)
    # outside the mask is painted white
    assert (out[0, 0] == 255).all()


def test_dense_match_recovers_known_pixel_under_warp(featurizer):
    img, mask = textured_object()
    wimg, wmask, A = warp(img, mask)
    src = dense_view(featurizer, img, mask > 0)
    tgt = dense_view(featurizer, wimg, wmask > 0)
    rng = np.random.default_rng(1)
    vs, us = np.nonzero(mask[130:370, 210:440])
    errs = []
    for k in rng.choice(len(vs), 25, replace=False):
        uv = np.array([us[k] + 210.0, vs[k] + 130.0])
        expect = A @ np.array([uv[0], uv[1], 1.0])
        got, score = match_pixel(src, uv, tgt)
        errs.append(np.linalg.norm(got - expect))
    errs = np.array(errs)
    assert np.median(errs) < 6.0, errs
    assert np.mean(errs < 15.0) >= 0.8, errs


def test_nearest_mask_pixel_snaps_within_radius():
    m = np.zeros((50, 50), bool)
    m[10:20, 10:20] = True
    assert nearest_mask_pixel(m, 15, 15, 5) == (15, 15)
    assert nearest_mask_pixel(m, 15, 30, 50) == (15, 19)
    assert nearest_mask_pixel(m, 45, 45, 5) is None
