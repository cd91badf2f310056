"""Shadows of tabletop images (`generate/shadows.py`): they only darken, fall away from the
light, never change masks, depth, XYZ or gt, and are seeded. (An object's own pixels change only
by the background share they let through: `render_frame` multiplies that share alone.)"""

from __future__ import annotations

import shutil

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.generate.shadows import Shadow, draw_shadow, shade


def test_shade_darkens_under_the_shifted_coverage_only():
    a = np.zeros((60, 80), np.float32)
    a[20:30, 20:30] = 1.0
    f = shade(a, Shadow(dx=12.0, dy=0.0, sigma=2.0, strength=0.5, contact_sigma=1.0,
                        contact_strength=0.2))
    assert f.dtype == np.float32 and f.min() > 0 and f.max() <= 1.0
    assert f[25, 37] < 0.6                      # under the cast shadow, 12 px to the right
    assert f[25, 5] == 1.0 and f[55, 75] == 1.0  # far from the object: untouched
    assert f[25, 37] < f[25, 13]                # the shadow falls away from the light
    assert draw_shadow(np.random.default_rng(1), 480, 0.0, 0.6) is None
    s1 = draw_shadow(np.random.default_rng(1), 480, 1.0, 0.6)
    assert s1 == draw_shadow(np.random.default_rng(1), 480, 1.0, 0.6)
    assert 0 < s1.strength <= 0.6 and 0.02 * 480 <= np.hypot(s1.dx, s1.dy) <= 0.08 * 480


def _render(run_cli, recon_ws, ws, prob: str, monkeypatch):
    shutil.copytree(recon_ws, ws, ignore=shutil.ignore_patterns("train_pbr", "xyz_crop", "bop"))
    monkeypatch.setenv("SGPOSE_RENDER_OCCLUDED_SHADOW_PROB", prob)
    monkeypatch.setenv("SGPOSE_RENDER_OCCLUDED_IMAGE_FORMAT", "png")
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug,block", "--n", "4")
    assert res.code == 0, res.err
    return ws / "train_pbr/000000"


def test_shadows_only_darken_the_background_and_leave_the_labels(run_cli, recon_ws, tmp_path,
                                                                 monkeypatch):
    off = _render(run_cli, recon_ws, tmp_path / "off", "0", monkeypatch)
    on = _render(run_cli, recon_ws, tmp_path / "on", "1", monkeypatch)
    again = _render(run_cli, recon_ws, tmp_path / "again", "1", monkeypatch)
    labels = lambda d: {p.relative_to(d): p.read_bytes() for sub in  # noqa: E731
                        ("mask", "mask_visib", "depth") for p in (d / sub).glob("*.png")}
    assert labels(off) == labels(on) and len(labels(off)) > 8
    for name in ("scene_gt.json", "scene_gt_info.json"):
        assert (off / name).read_bytes() == (on / name).read_bytes()
    xo, xn = (sorted((d.parents[1] / "xyz_crop/train_pbr/000000").glob("*")) for d in (off, on))
    assert [p.read_bytes() for p in xo] == [p.read_bytes() for p in xn] and xo
    darker = 0
    for p in sorted((off / "rgb").glob("*.png")):
        a = io.read_image(p).astype(int)
        b = io.read_image(on / "rgb" / p.name).astype(int)
        assert (b <= a).all()                                   # never lighter
        assert (io.read_image(again / "rgb" / p.name) == b).all()    # seeded
        darker += int((b < a).any(-1).sum())
    assert darker > 500
