"""Appearance encoders and dense backbones: the offline defaults, guarded CLIP / DINOv2 paths (their real tests
run only when local weights are configured), spec parsing, thread handling, point-cloud helpers."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from afford_studio.perception.features import (ClipEncoder, Dinov2Dense, EfficientNetLiteEncoder,
                                               FeatureModelUnavailable, make_crop, make_featurizer,
                                               make_global_encoder, torch_threads)
from afford_studio.perception.pointcloud import (align_vectors, connected_components, fit_plane_ransac,
                                                 rotation_about, voxel_downsample)


def blob_image(seed, shift=0):
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((240, 320, 3), 230, np.uint8)
    for _ in range(25):
        c = tuple(int(x) for x in rng.integers(0, 255, 3))
        cv2.circle(img, (int(rng.integers(60, 260)) + shift, int(rng.integers(40, 200))), int(rng.integers(5, 30)), c, -1)
    m = np.zeros((240, 320), bool)
    m[30:210, 50 + shift:270 + shift] = True
    return img, m


def test_effnet_embedding_is_unit_norm_and_discriminative():
    enc = EfficientNetLiteEncoder()
    a, ma = blob_image(0)
    a2, ma2 = blob_image(0, shift=20)  # same object, moved
    b, mb = blob_image(1)
    Z = enc.embed([make_crop(x, m, 224)[0] for x, m in ((a, ma), (a2, ma2), (b, mb))])
    assert Z.shape == (3, 1280)
    np.testing.assert_allclose(np.linalg.norm(Z, axis=1), 1.0, atol=1e-5)
    assert Z[0] @ Z[1] > Z[0] @ Z[2]


def test_encoder_specs_and_missing_weights(tmp_path):
    assert make_global_encoder("effnet-lite0").name == "effnet-lite0"
    with pytest.raises(FeatureModelUnavailable):
        ClipEncoder(str(tmp_path / "nope.pt"))
    with pytest.raises(FeatureModelUnavailable):
        Dinov2Dense(str(tmp_path / "nope"))
    with pytest.raises(ValueError):
        make_global_encoder("resnet")
    f = make_featurizer("xfeat*2,effnet")
    assert f.name == "xfeat*2+effnet*1"
    with pytest.raises(ValueError):
        make_featurizer("sift")


def test_dense_featurizer_unit_norm_grid():
    f = make_featurizer()
    img, m = blob_image(2)
    crop, _ = make_crop(img, m, f.crop_size)
    F = f(crop)
    assert F.shape[1:] == (f.grid, f.grid)
    np.testing.assert_allclose(F.norm(dim=0).numpy(), 1.0, atol=1e-4)


def test_torch_threads_restored():
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


@pytest.mark.skipif(not os.environ.get("AFFORD_STUDIO_CLIP_WEIGHTS"),
                    reason="set AFFORD_STUDIO_CLIP_WEIGHTS to local CLIP weights (open_clip file or HF folder)")
def test_clip_encoder_with_local_weights():
    enc = make_global_encoder("clip:" + os.environ["AFFORD_STUDIO_CLIP_WEIGHTS"])
    a, ma = blob_image(0)
    a2, ma2 = blob_image(0, shift=20)
    b, mb = blob_image(1)
    Z = enc.embed([make_crop(x, m, 224)[0] for x, m in ((a, ma), (a2, ma2), (b, mb))])
    assert Z.shape == (3, enc.dim)
    assert Z[0] @ Z[1] > Z[0] @ Z[2]


@pytest.mark.skipif(not os.environ.get("AFFORD_STUDIO_DINOV2_WEIGHTS"),
                    reason="set AFFORD_STUDIO_DINOV2_WEIGHTS to a local DINOv2 transformers folder")
def test_dinov2_dense_with_local_weights():
    f = make_featurizer("dinov2:" + os.environ["AFFORD_STUDIO_DINOV2_WEIGHTS"] + ",xfeat")
    img, m = blob_image(2)
    F = f(make_crop(img, m, f.crop_size)[0])
    assert F.shape[1:] == (f.grid, f.grid)


def test_pointcloud_helpers():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)] + rng.normal(0, 0.001, (2000, 3))
    noise = rng.uniform(-1, 1, (200, 3))
    n, d, inl = fit_plane_ransac(np.r_[plane, noise], 0.005, normal_hint=np.array([0, 0, 1.0]))
    assert abs(abs(n[2]) - 1) < 1e-3 and inl[:2000].mean() > 0.95
    pts = np.r_[rng.normal(0, 0.01, (100, 3)), rng.normal(1, 0.01, (50, 3))]
    lab = connected_components(pts, 0.1)
    assert (lab[:100] == 0).all() and (lab[100:] == 1).all()
    assert len(voxel_downsample(rng.uniform(0.1, 0.4, (100, 3)), 0.5)) == 1
    a, b = np.array([1.0, 0, 0]), np.array([0, 1.0, 1.0]) / np.sqrt(2)
    np.testing.assert_allclose(align_vectors(a, b) @ a, b, atol=1e-12)
    R = rotation_about([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
