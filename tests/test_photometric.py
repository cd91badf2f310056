"""Photometric statistics of ROIs and the noise drawn from the real views (pose/photometric.py)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from sgpose_cli.errors import InvalidInputError
from sgpose_cli.pose.config import pose_preset
from sgpose_cli.pose.data import colour_augment, jpeg_roundtrip
from sgpose_cli.pose.photometric import PhotometricStats, noise_sigma, roi_stats
from sgpose_cli.pose.train import PoseTraining


def _smooth(h: int = 128, w: int = 128) -> np.ndarray:
    """A smooth (H,W) float image: a ramp and a slow sinusoid, in [0.2, 0.8]."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    return 0.5 + 0.2 * (xs / w - 0.5) + 0.1 * np.sin(ys / 17.0) * np.cos(xs / 23.0)


@pytest.mark.parametrize("sigma", [0.002, 0.01, 0.04])
def test_noise_sigma_recovers_added_gaussian_noise(sigma):
    rng = np.random.default_rng(3)
    img = _smooth() + rng.normal(0, sigma, (128, 128)).astype(np.float32)
    assert noise_sigma(img) == pytest.approx(sigma, rel=0.05, abs=2e-4)
    assert noise_sigma(_smooth()) < 2e-4          # structure alone barely excites it


def test_roi_stats_of_a_flat_colour():
    roi = np.broadcast_to(np.array([0.6, 0.3, 0.15], np.float32), (32, 32, 3))
    lum, con, noise, rg, bg = roi_stats(roi)
    assert lum == pytest.approx(0.35) and con == pytest.approx(0, abs=1e-6)
    assert noise == pytest.approx(0, abs=1e-6)
    assert rg == pytest.approx(2.0, rel=1e-4) and bg == pytest.approx(0.5, rel=1e-4)
    assert np.allclose(roi_stats(np.ascontiguousarray(roi.transpose(2, 0, 1))),
                       (lum, con, noise, rg, bg))


def test_noise_levels_add_in_quadrature_and_never_go_negative():
    real = np.zeros((3, 5))
    real[:, 2] = [0.005, 0.002, 0.0]
    syn = np.zeros((4, 5))
    syn[:, 2] = [0.003, 0.003, 0.003, 0.003]
    lv = PhotometricStats(real, syn).noise_levels()
    assert np.allclose(lv, [0.004, 0.0, 0.0])
    s = PhotometricStats(real, syn).summary()
    assert s["n_real"] == 3 and s["real"]["noise"][1] == pytest.approx(0.002)


def test_views_noise_sets_the_added_sigma_and_jpeg_codes_8_bit():
    img = np.broadcast_to(_smooth(64, 64)[..., None], (64, 64, 3)).copy()
    got = []
    for seed in range(40):        # colour_augment's own blur and gains set aside: residual noise
        out = colour_augment(img, np.random.default_rng(seed), np.array([0.02]))
        got.append(noise_sigma(out.mean(-1)) * np.sqrt(3))   # grey of 3 channels: sigma / sqrt 3
    assert np.median(got) == pytest.approx(0.02, rel=0.35)
    a = colour_augment(img, np.random.default_rng(1), np.array([0.02]), jpeg_prob=1.0)
    b = colour_augment(img, np.random.default_rng(1), np.array([0.02]), jpeg_prob=1.0)
    assert np.array_equal(a, b) and a.dtype == np.float32
    assert np.allclose(a * 255, np.round(a * 255), atol=1e-3)
    j = jpeg_roundtrip(img, 90)
    assert np.abs(j - img).mean() < 0.01 and not np.array_equal(j, img)


def test_training_with_views_noise_measures_the_export(example_export, tmp_path):
    root = example_export / "bop/example"
    cfg = replace(pose_preset("tiny"), iterations=2, noise="views", jpeg_prob=0.5)
    tr = PoseTraining(root, tmp_path / "p", cfg, [1, 2])
    st = tr.photometric
    assert st is not None and len(st.real) == len(tr.real) > 0 and len(st.synthetic) > 0
    assert tr.ds_syn.noise_levels is not None and len(tr.ds_syn.noise_levels) == len(st.real)
    assert not tr.ds_real.noise_levels.any()          # real ROIs keep their own noise
    tr.train()
    assert np.isfinite(tr.log[-1]["loss"])
    fixed = PoseTraining(root, tmp_path / "q", replace(cfg, noise="fixed"), [1, 2])
    assert fixed.photometric is None and fixed.ds_syn.noise_levels is None
    json.dumps(st.summary())


def test_views_noise_without_real_images_names_the_key(example_export, tmp_path):
    root = tmp_path / "export"
    shutil.copytree(example_export / "bop/example", root)
    shutil.rmtree(root / "train_real")
    cfg = replace(pose_preset("tiny"), noise="views")
    with pytest.raises(InvalidInputError) as e:
        PoseTraining(root, tmp_path / "p", cfg, [1, 2])
    assert e.value.key == "noise" and "train_real" in str(e.value)
