"""Reconstruction: carving, warping identity, schedule, a tiny fit, bit-exact resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sgpose_cli.bop import io
from sgpose_cli.recon.config import recon_config
from sgpose_cli.steps.config import flat_values
from sgpose_cli.recon.data import load_view
from sgpose_cli.recon.init import carve_box
from sgpose_cli.recon import prune_passes
from sgpose_cli.recon.trainer import Trainer
from sgpose_cli.recon.warp import forward_warp


@pytest.fixture(scope="module")
def mug_views(example_root, tmp_path_factory):
    """Views file of the example mug (10 views, visib >= 0.6) from the CLI."""
    from sgpose_cli.cli.main import main
    ws = tmp_path_factory.mktemp("ws")
    assert main(["-q", "-w", str(ws), "select-views", "--dataset", str(example_root), "--obj",
                 "mug", "--n", "8", "--min-visib", "0.6"]) == 0
    return ws, json.loads((ws / "views/obj_000001/views.json").read_text())


def _views(doc, res=48):
    from pathlib import Path
    return [load_view(Path(doc["dataset"]), r, res, 0.15) for r in doc["selected"]]


def test_crop_intrinsics_are_exact(mug_views):
    """A model point projects to the same place in the crop as in the full image."""
    ws, doc = mug_views
    r = doc["selected"][0]
    v = _views(doc, res=64)[0]
    K = np.asarray(r["cam_K"]).reshape(3, 3)
    p = np.array([0.01, -0.02, 0.015])
    X = v.R @ p + v.t
    full = K @ (X * 1000)
    crop = v.K @ X
    x0, y0, side = __import__("sgpose_cli.recon.data", fromlist=["crop_box"]).crop_box(
        io.read_mask(__import__("pathlib").Path(doc["dataset"]) / r["mask"]), 0.15)
    s = 64 / side
    u_full = full[:2] / full[2]
    u_crop = crop[:2] / crop[2]
    np.testing.assert_allclose(u_crop, s * (u_full - [x0, y0] + 0.5) - 0.5, atol=1e-9)


def test_min_resolution_upsamples_small_crops_only(mug_views):
    """Native crops below min_resolution are upsampled to it, with K scaled exactly; larger
    ones stay native; a fixed resolution overrides both."""
    from pathlib import Path

    from sgpose_cli.recon.data import crop_size
    assert crop_size(80, 0, 128) == 128 and crop_size(200, 0, 128) == 200
    assert crop_size(80, 64, 128) == 64 and crop_size(80, 0, 0) == 80
    ws, doc = mug_views
    r = doc["selected"][0]
    root = Path(doc["dataset"])
    native = load_view(root, r, 0, 0.15)
    side = native.image.shape[0]
    up = load_view(root, r, 0, 0.15, min_resolution=2 * side)
    assert up.image.shape[:2] == (2 * side, 2 * side)
    # a pixel centre u of the native crop is at 2 (u + 0.5) - 0.5 in the upsampled one
    X = native.R @ np.array([0.005, 0.01, -0.01]) + native.t
    u_nat = (native.K @ X)[:2] / X[2]
    u_up = (up.K @ X)[:2] / X[2]
    np.testing.assert_allclose(u_up, 2 * (u_nat + 0.5) - 0.5, atol=1e-9)
    assert abs(up.mask.mean() - native.mask.mean()) < 0.02
    same = load_view(root, r, 0, 0.15, min_resolution=side // 2)
    assert same.image.shape == native.image.shape


def test_carved_cuboid_contains_object_and_is_tight(mug_views, example_root):
    ws, doc = mug_views
    lo, hi = carve_box(_views(doc, res=96), grid=64, margin=0.10)
    info = io.load_models_info(example_root / "models/models_info.json")[1]
    glo = np.array([info["min_x"], info["min_y"], info["min_z"]]) / 1000
    ghi = glo + np.array([info["size_x"], info["size_y"], info["size_z"]]) / 1000
    assert np.all(lo <= glo + 0.002) and np.all(hi >= ghi - 0.002)   # contains (2 mm slack)
    assert np.all((hi - lo) <= 1.5 * (ghi - glo))                     # and is not much larger


def test_zero_perturbation_warp_reproduces_the_image():
    rng = np.random.default_rng(0)
    h = w = 40
    K = np.array([[60.0, 0, 19.5], [0, 60.0, 19.5], [0, 0, 1]])
    img = rng.random((h, w, 3)).astype(np.float32)
    ys, xs = np.mgrid[0:h, 0:w]
    depth = 0.8 + 0.001 * xs + 0.002 * ys            # a tilted plane (m)
    mask = (xs - 20) ** 2 + (ys - 20) ** 2 < 150
    R = np.eye(3)
    t = np.array([0.0, 0.0, 0.8])
    out, valid = forward_warp(img, depth, mask, K, R, t, R, t)
    assert np.array_equal(valid, mask)
    assert np.array_equal(out[mask], img[mask])
    # A real perturbation moves pixels and keeps a z-buffered subset.
    from sgpose_cli.geometry.rotations import euler_xyz_matrix
    out2, valid2 = forward_warp(img, depth, mask, K, R, t, euler_xyz_matrix(0.3, 0.0, 0.0) @ R,
                                t + [0.04, 0, 0])
    assert 0.5 * mask.sum() < valid2.sum() <= mask.sum() and not np.array_equal(valid2, mask)


def test_schedule_switches_terms_at_fractions(mug_views):
    ws, doc = mug_views
    cfg = recon_config(iterations=300, resolution=32, checkpoint_every=10 ** 6, log_every=1,
                      densify_every=50, warp_at=4999 / 30000, warp_until=0.8)
    tr = Trainer(_views(doc, res=32), cfg)
    tr.train()
    first = {k: min(r["it"] for r in tr.log if k in r) for k in ("geo", "normal")}
    assert first["geo"] == cfg.at(3000 / 30000) == 30
    assert first["normal"] == cfg.at(7000 / 30000) == 70
    warp = [e for e in tr.events if e["event"] == "warp"]
    assert [e["it"] for e in warp] == [cfg.at(4999 / 30000)] == [50]
    assert warp[0]["views"] > 0
    assert not any(r["warp"] for r in tr.log if r["it"] <= 50 or r["it"] > 240)
    share = np.mean([r["warp"] for r in tr.log if 50 < r["it"] <= 240])
    assert 0.25 < share < 0.55   # warp_share 0.4 of the iterations in the warp span
    prunes = [e["it"] for e in tr.events if e["event"] == "floater_prune"]
    assert prunes == [cfg.at(f) for f in cfg.pruning.prune_at]


def test_warp_views_can_stay_out_of_densification(mug_views, monkeypatch):
    """warp_densify = false: only the given views add to the densification statistics."""
    from sgpose_cli.recon.model import Surfels
    ws, doc = mug_views
    cfg = recon_config(iterations=120, resolution=32, checkpoint_every=10 ** 6, log_every=1,
                      densify_every=50, warp_at=0.25, warp_densify=False, prune=False)
    calls = []
    orig = Surfels.add_stats
    monkeypatch.setattr(Surfels, "add_stats", lambda self, *a: (calls.append(1), orig(self, *a)))
    tr = Trainer(_views(doc, res=32), cfg)
    tr.train()
    n_warp = sum(r["warp"] for r in tr.log)
    assert n_warp > 10 and len(calls) == 120 - n_warp


def test_warp_depth_tolerance_drops_unsure_pixels(mug_views, monkeypatch):
    """warp_depth_tol keeps only pixels whose alpha and peak depths agree: a tighter tolerance
    hands a strict subset of the rendered-depth pixels to the warp, which still makes views."""
    import sgpose_cli.recon.warp as trainer_mod
    ws, doc = mug_views
    orig = trainer_mod.synthetic_views
    seen: dict[float, list] = {}
    for tol in (0.0, 0.02):
        seen[tol] = []
        monkeypatch.setattr(trainer_mod, "synthetic_views",
                            lambda v, depth, *a, _s=seen[tol]: (_s.append(depth > 0),
                                                                orig(v, depth, *a))[1])
        cfg = recon_config(iterations=60, resolution=32, checkpoint_every=10 ** 6,
                          warp_at=1.0, warp_depth_tol=tol, prune=False)
        tr = Trainer(_views(doc, res=32), cfg)
        tr.train()
        seen[tol].append(len(tr.warp_views))
    full, tight = seen[0.0], seen[0.02]
    assert all(not (b & ~a).any() for a, b in zip(full[:-1], tight[:-1]))   # subsets
    assert 0 < sum(b.sum() for b in tight[:-1]) < sum(a.sum() for a in full[:-1])
    assert full[-1] > 0 and tight[-1] > 0


def test_tiny_fit_raises_heldout_psnr_and_accuracy(mug_views, example_root):
    """500 iterations at 48 px (a pixel is about 4 mm on the mug): held-out PSNR +3 dB or more,
    mask IoU > 0.75, and the stated accuracy acc@5mm >= 0.3, comp@5mm >= 0.35 (measured at
    0.38 / 0.46)."""
    from pathlib import Path

    from sgpose_cli.recon.report import heldout_scores
    from sgpose_cli.recon.run import heldout_records
    from sgpose_cli.metrics.recon_metrics import point_cloud_scores
    ws, doc = mug_views
    torch.manual_seed(0)
    cfg = recon_config(iterations=500, resolution=48, checkpoint_every=10 ** 6)
    tr = Trainer(_views(doc, res=48), cfg)
    held = [load_view(Path(doc["dataset"]), r, 48, 0.15) for r in heldout_records(doc)][:5]
    before = heldout_scores(tr.model, tr.degree(), held)
    tr.train()
    after = heldout_scores(tr.model, tr.degree(), held)
    assert after["heldout_psnr"] > before["heldout_psnr"] + 3.0, (before, after)
    assert after["heldout_mask_iou"] > 0.75
    gt = io.load_ply(example_root / "models/obj_000001.ply")
    sp = tr.model.to_splat("mm")
    pc = point_cloud_scores(sp.means[sp.opacities >= 0.5], gt.pts, gt.faces)
    assert pc["acc@5mm"] >= 0.3 and pc["comp@5mm"] >= 0.35, pc


def test_resume_after_interrupt_is_bit_exact(mug_views, tmp_path):
    ws, doc = mug_views
    cfg = recon_config(iterations=60, resolution=32, checkpoint_every=20, densify_every=20)
    ref = Trainer(_views(doc, res=32), cfg)
    ref.train()

    class Stop(Exception):
        pass

    def stop_at_30(rec):
        if rec["it"] == 30:
            raise Stop
    t1 = Trainer(_views(doc, res=32), cfg, ckpt_dir=tmp_path)
    with pytest.raises(Stop):
        t1.train(stop_at_30)
    t2 = Trainer(_views(doc, res=32), cfg, ckpt_dir=tmp_path)
    assert t2.it == 20                      # resumed from the last checkpoint
    t2.train()
    for k in ref.model.p:
        assert torch.equal(ref.model.p[k], t2.model.p[k]), k
    assert [r["loss"] for r in ref.log] == [r["loss"] for r in t2.log]


def test_cli_reconstruct_writes_outputs(run_cli, mug_views, example_root):
    ws, doc = mug_views
    res = run_cli("-w", ws, "reconstruct", "--obj", "mug", "--iterations", "60",
                  "--resolution", "32", "--eval-model", example_root / "models/obj_000001.ply",
                  "--json")
    assert res.code == 0, res.err
    out = ws / "splats/obj_000001"
    for f in ("point_cloud.ply", "point_cloud_2dgs.ply", "metrics.json", "config.toml",
              "train_curve.png", "views.png", "ckpt/last.pt"):
        assert (out / f).is_file(), f
    from sgpose_cli.splat.ply import read_splat_ply
    sp = read_splat_ply(out / "point_cloud.ply")
    assert sp.units == "mm" and len(sp.means) > 0
    assert np.abs(sp.means).max() < 500        # model frame, mm
    m = json.loads((out / "metrics.json").read_text())
    assert {"acc@1mm", "acc@3mm", "acc@5mm", "comp@5mm"} <= set(m["pointcloud"])
    again = run_cli("-w", ws, "reconstruct", "--obj", "mug", "--iterations", "60",
                    "--resolution", "32", "--eval-model", example_root / "models/obj_000001.ply",
                    "--json")
    assert again.json()["status"] == "skipped"
    missing = run_cli("-w", ws, "reconstruct", "--obj", "block")
    assert missing.code == 3 and "views.json" in missing.err


def test_native_resolution_crops_of_different_sizes(run_cli, mug_views, monkeypatch):
    """--resolution 0 trains on crops of their native, differing sizes; the sheet still builds."""
    from pathlib import Path
    ws, doc = mug_views
    sides = {load_view(Path(doc["dataset"]), r, 0, 0.15).image.shape[0] for r in doc["selected"]}
    assert len(sides) > 1
    monkeypatch.setenv("SGPOSE_RECONSTRUCT_MIN_RESOLUTION", "0")   # no upsampling floor
    res = run_cli("-w", ws, "reconstruct", "--obj", "mug", "--iterations", "20", "--resolution",
                  "0", "--force", "--json")
    assert res.code == 0, res.err
    from sgpose_cli.bop.io import read_image
    sheet = read_image(ws / "splats/obj_000001/views.png")
    # 5 rows of 4 titled panels (about 220 px each) and a colour bar
    assert sheet.shape[1] > 4 * 200 and 5 * 180 < sheet.shape[0] < sheet.shape[1] * 1.5
    cfg = (ws / "splats/obj_000001/config.toml").read_text()
    assert "min_resolution = 0" in cfg


def _frontal_pair(depths=(0.5, 0.52)):
    """Fronto-parallel surfels on the axis of the first camera (a second one is 11 deg off)."""
    from sgpose_cli.recon.data import View
    from sgpose_cli.recon.model import Surfels
    n = len(depths)
    cfg = recon_config(iterations=1, hidden_weight_px=0.1)
    K = np.array([[40.0, 0, 15.5], [0, 40.0, 15.5], [0, 0, 1]])
    def view(R):  # a camera looking at (0, 0, 0.5) m
        t = np.array([0, 0, 0.5]) - R @ np.array([0, 0, 0.5])
        return View(0, np.zeros((32, 32, 3), np.float32), np.ones((32, 32), bool),
                    np.zeros((32, 32), bool), K, R, t)
    c, s = np.cos(0.2), np.sin(0.2)
    params = {"means": torch.tensor([[0.0, 0.0, z] for z in depths]),
              "quats": torch.tensor([[1.0, 0, 0, 0]] * n),
              "log_scales": torch.log(torch.full((n, 2), 0.05)),
              "logit_opacity": torch.full((n,), 4.6),       # o = 0.99
              "sh0": torch.zeros(n, 1, 3), "shN": torch.zeros(n, 3, 3)}
    tr = Trainer([view(np.eye(3)), view(np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]))], cfg)
    tr.model = Surfels(params, cfg, extent=1.0)
    return tr


def test_view_weights_equal_the_blend_weights_and_hidden_surfels_go():
    """Per-surfel weight sums equal the compositing weights from single-surfel alphas
    (front: sum a_f, behind it: sum (1 - a_f) a_b) and add up to the rendered alpha; with a
    threshold between the two, the back surfel is pruned and the front one stays."""
    from sgpose_cli.recon.model import Surfels
    from sgpose_cli.recon.render import render
    tr = _frontal_pair()
    W = prune_passes.view_weights(tr.model, tr.views)
    assert W.shape == (2, 2)
    for k, v in enumerate(tr.views):
        both = float(render(tr.model, v, 0)["alpha"].detach().sum())
        a = []
        for i in range(2):
            one = Surfels({n: p.detach()[i:i + 1] for n, p in tr.model.p.items()}, tr.cfg, 1.0)
            a.append(render(one, v, 0)["alpha"].detach())
        want = [float(a[0].sum()), float(((1 - a[0]) * a[1]).sum())]
        assert abs(float(W[0, k]) - want[0]) < 1e-3 * want[0]
        assert abs(float(W[1, k]) - want[1]) < 1e-3 * want[0]
        assert abs(float(W[:, k].sum()) - both) < 1e-3 * both
    tr.cfg.pruning.hidden_weight_px = 0.5 * float(W[1].max() + W[0].max())
    assert prune_passes.prune_hidden(tr.model, tr.views, tr.cfg, min_keep=1) == 1
    assert len(tr.model) == 1 and abs(float(tr.model.p["means"][0, 2].detach()) - 0.5) < 1e-9


def test_interior_surfels_against_planes():
    """Two cameras over a rendered plane: a centre 5 cm behind the surface in both views is
    interior; 5 mm behind (within the 1 cm tolerance) is not; behind in one view but on the
    surface in the other is not; one that projects onto no rendered object pixel is not."""
    from sgpose_cli.recon.prune import interior_clearance, interior_surfels
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 31.5], [0, 0, 1]])
    alpha = np.zeros((64, 64))
    alpha[16:48, 16:48] = 1.0
    I = np.eye(3)
    cam_a = (K, I, np.zeros(3), alpha, np.full((64, 64), 1.0))     # surface at z = 1 m
    deep = np.full((64, 64), 1.0)
    deep[:, 32:] = 1.1                                             # right half 10 cm deeper
    cam_b = (K, I, np.zeros(3), alpha, deep)
    pts = np.array([[-0.05, 0.0, 1.05],    # left: 5 cm behind in both -> interior
                    [-0.05, 0.0, 1.005],   # left: 5 mm behind -> within tol
                    [0.05, 0.0, 1.05],     # right: behind in a, in front in b -> kept
                    [0.5, 0.0, 1.05]])     # projects off the rendered object -> kept
    clear = interior_clearance(pts, [cam_a, cam_b])
    assert np.allclose(clear[:3], [0.05, 0.005, -0.05]) and clear[3] == -np.inf
    assert interior_surfels(clear, tol=0.01).tolist() == [True, False, False, False]
    one = interior_surfels(interior_clearance(pts, [cam_a]), tol=0.01)
    assert one.tolist() == [True, False, True, False]
    # a cap keeps the deepest: move the third 1 cm deeper, allow one of the two
    pts[2, 2] = 1.06
    capped = interior_surfels(interior_clearance(pts, [cam_a]), tol=0.01, max_share=0.25)
    assert capped.tolist() == [False, False, True, False]


def test_prune_interior_drops_the_surfel_behind_an_opaque_one():
    """Of two fronto-parallel surfels 2 cm apart, the back one is behind the rendered surface
    in both views and goes; 5 mm apart (under the 1 cm tolerance) both stay."""
    tr = _frontal_pair((0.5, 0.52))
    tr.size, tr.cfg.pruning.interior_tol = 1.0, 0.01
    assert prune_passes.prune_interior(tr.model, tr.views, tr.cfg, 0, tr.size,
                                       max_share=0.2, min_keep=1) == 0      # cap: 0.4 surfels
    assert prune_passes.prune_interior(tr.model, tr.views, tr.cfg, 0, tr.size,
                                       max_share=1.0, min_keep=2) == -1     # 1 < 2: refused
    assert len(tr.model) == 2
    assert prune_passes.prune_interior(tr.model, tr.views, tr.cfg, 0, tr.size,
                                       max_share=1.0, min_keep=1) == 1
    assert abs(float(tr.model.p["means"][0, 2].detach()) - 0.5) < 1e-9
    tr = _frontal_pair((0.5, 0.505))
    tr.size, tr.cfg.pruning.interior_tol = 1.0, 0.01
    assert prune_passes.prune_interior(tr.model, tr.views, tr.cfg, 0, tr.size,
                                       max_share=1.0, min_keep=1) == 0 and len(tr.model) == 2


def test_surface_points_lie_on_the_rendered_plane():
    """Back-projected median-depth pixels of a fronto-parallel surfel at z = 0.5 m lie on that
    plane (mm, model frame)."""
    from sgpose_cli.recon.report import surface_points
    tr = _frontal_pair(depths=(0.5,))
    P = surface_points(tr.model, tr.degree(), tr.views[:1])
    assert len(P) > 50
    assert np.abs(P[:, 2] - 500.0).max() < 1e-2


def test_depth_error_report_against_a_shifted_reference(mug_views, tmp_path):
    """Reference = rendered median depth + 2 mm: signed median -2 mm, all within 3 mm, none
    within 1 mm; pixels without a reference are left out; the sheet is a readable PNG."""
    from sgpose_cli.metrics.recon_eval import depth_error_report
    from sgpose_cli.recon.render import render
    ws, doc = mug_views
    views = _views(doc, res=32)[:3]
    tr = Trainer(views, recon_config(iterations=10, resolution=32))
    refs, n = [], 0
    for v in views:
        with torch.no_grad():
            out = render(tr.model, v, 0)
        d = out["depth_median"].numpy() * 1000.0
        g = np.where(d > 0, d + 2.0, 0.0)
        g[: g.shape[0] // 2] = 0.0          # no reference in the top half
        refs.append(g)
        n += int(((out["alpha"].numpy() > 0.5) & v.mask & (g > 0)).sum())
    s = depth_error_report(tr.model, tr.degree(), views, refs, tmp_path / "e.png")
    assert s["pixels"] == n > 0
    assert abs(s["median_signed_mm"] + 2.0) < 1e-3 and abs(s["median_abs_mm"] - 2.0) < 1e-3
    assert s["within_1mm"] == 0.0 and s["within_3mm"] == 1.0
    img = io.read_image(tmp_path / "e.png")
    assert img.shape[0] > 3 * 180 and img.shape[1] > 2 * 200    # 3 rows of 2 titled panels


def test_config_that_would_switch_warping_off_is_refused(run_cli, mug_views, monkeypatch):
    """warp_until before warp_at would silently draw no synthetic view: exit 3, key named."""
    ws, _ = mug_views
    out = ws / "splats/obj_000001"
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} if out.is_dir() else {}
    (ws / "sgpose.toml").write_text("[reconstruct]\nwarp_at = 0.5\nwarp_until = 0.2\n")
    res = run_cli("-w", ws, "reconstruct", "--obj", "mug", "--iterations", "20")
    assert res.code == 3
    assert "sgpose.toml" in res.err and "reconstruct.warp_until" in res.err
    assert "Traceback" not in res.err
    (ws / "sgpose.toml").unlink()
    monkeypatch.setenv("SGPOSE_RECONSTRUCT_GEO_FROM", "1.5")
    res = run_cli("-w", ws, "reconstruct", "--obj", "mug", "--iterations", "20")
    assert res.code == 3 and "SGPOSE_RECONSTRUCT_GEO_FROM" in res.err
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} if out.is_dir() else {}
    assert after == before                    # nothing already written is touched
    assert recon_config(warp=False, warp_until=0.1).problems() == []
    assert [k for k, _ in recon_config(hull_margin_px=-1.0).problems()] == ["hull_margin_px"]


def test_size_split_halves_wide_surfels_without_gradient():
    """split_size_frac: surfels wider than the cut split into two children (sigma / 1.6) even
    with no screen-space gradient; narrow ones are left alone."""
    from sgpose_cli.recon.model import Surfels
    from sgpose_cli.steps.config import with_values
    cfg = recon_config(split_size_frac=0.01, prune_opacity=0.0)
    n = 300
    sig = torch.where(torch.arange(n) < 100, 0.02, 0.002)     # box diagonal 1 m: cut 0.01
    params = {"means": torch.zeros(n, 3), "quats": torch.tensor([[1.0, 0, 0, 0]] * n),
              "log_scales": torch.log(sig)[:, None].repeat(1, 2),
              "logit_opacity": torch.full((n,), 2.0), "sh0": torch.zeros(n, 1, 3),
              "shN": torch.zeros(n, 3, 3)}
    m = Surfels(params, cfg, extent=1.0)
    ev = m.densify_and_prune(1.0, 10, torch.Generator().manual_seed(0), 64)
    assert ev["split"] == 100 and ev["cloned"] == 0
    assert len(m) == 200 + 2 * 100
    s = m.scales.max(1).values
    assert torch.allclose(torch.sort(s).values[-200:], torch.full((200,), 0.02 / 1.6))
    assert int((s < 0.003).sum()) == 200
    # at the surfel cap only the widest split, the rest wait for room
    capped = with_values(cfg, {"max_surfels": n + 40})
    w0 = torch.linspace(0.011, 0.03, n)                          # every one over the cut
    params["log_scales"] = torch.log(w0)[:, None].repeat(1, 2)
    m = Surfels(params, capped, extent=1.0)
    ev = m.densify_and_prune(1.0, 10, torch.Generator().manual_seed(0), 64)
    assert ev["split"] == 40 and len(m) == n + 40
    w = m.scales.detach().max(1).values
    assert w.max() < w0[n - 40]                                  # the 40 widest went
    assert torch.allclose(torch.sort(w[:n - 40]).values, w0[:n - 40])   # the rest untouched
    assert torch.allclose(torch.sort(w[n - 40:]).values,
                          torch.sort(w0[n - 40:].repeat(2)).values / 1.6)


def test_visual_hull_surface_encloses_the_object_and_hugs_it(mug_views, example_root):
    """The hull's boundary voxels: every GT surface point projects inside every mask (the hull
    contains the object) and the boundary lies near the mug wherever silhouettes touch it."""
    from scipy.spatial import cKDTree

    from sgpose_cli.metrics.recon_metrics import surface_samples
    from sgpose_cli.recon.init import inside_all_masks, visual_hull_surface
    ws, doc = mug_views
    views = _views(doc, res=96)
    gt = io.load_ply(example_root / "models/obj_000001.ply")
    S = surface_samples(gt.pts, gt.faces)[::50] / 1000.0
    # a surface point near a silhouette can round to a pixel just outside the mask: allow 1 px
    from dataclasses import replace

    from scipy.ndimage import binary_dilation
    grown = [replace(v, full_mask=binary_dilation(v.full_mask)) for v in views]
    assert inside_all_masks(grown, S).mean() > 0.995
    P = visual_hull_surface(views, step=0.003)
    d, _ = cKDTree(S).query(P)
    assert len(P) > 500
    assert np.median(d) < 0.004                 # (measured 2 mm at 3 mm voxels)
    assert inside_all_masks(views, P).all()


def test_outside_masks_matches_brute_force_distance():
    """A point is outside when its pixel lies more than the margin from every mask pixel (brute
    force over the mask's pixels), behind the camera, or off the crop."""
    from sgpose_cli.recon.data import View
    from sgpose_cli.recon.init import inside_all_masks, outside_masks
    rng = np.random.default_rng(3)
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 31.5], [0, 0, 1]])
    mask = np.zeros((64, 64), bool)
    mask[20:44, 18:40] = True
    mask[30:50, 36:52] = True
    R, t = np.eye(3), np.array([0.0, 0.0, 1.0])
    pts = np.c_[rng.uniform(-0.4, 0.4, (4000, 2)), rng.uniform(-0.2, 0.2, 4000)]
    pts[:5, 2] = -1.5                                   # behind the camera
    def view(t):
        return View(0, np.zeros((64, 64, 3), np.float32), mask, np.zeros_like(mask), K, R, t)
    got = outside_masks([view(t)], pts, 1.5)
    uv = (pts + t) @ K.T
    u = np.round(uv[:, 0] / uv[:, 2]).astype(int)
    v = np.round(uv[:, 1] / uv[:, 2]).astype(int)
    ys, xs = np.nonzero(mask)
    hit = np.zeros(len(pts), bool)
    for i in range(len(pts)):
        on = 0 <= u[i] < 64 and 0 <= v[i] < 64 and pts[i, 2] + t[2] > 0
        d = np.sqrt(((xs - u[i]) ** 2 + (ys - v[i]) ** 2).min()) if on else np.inf
        assert got[i] == (d > 1.5), (i, d)
        hit[i] = on and mask[v[i], u[i]]
    assert got[:5].all() and 0.2 < got.mean() < 0.9
    # A second view can only add outside points.
    two = outside_masks([view(t), view(t + [0.05, 0, 0])], pts, 1.5)
    assert (two >= got).all() and two.sum() > got.sum()
    # With no margin: inside exactly where the point's pixel is a mask pixel.
    assert np.array_equal(inside_all_masks([view(t)], pts), hit) and 0.1 < hit.mean() < 0.8


def test_hull_pruning_drops_centres_in_seen_free_space(mug_views):
    """A surfel inside every mask stays; one moved off the object in one view goes; the end of
    training logs the hull prune."""
    from sgpose_cli.recon.init import ray_centre
    from sgpose_cli.recon.model import Surfels
    ws, doc = mug_views
    views = _views(doc, res=32)
    cfg = recon_config(iterations=40, resolution=32, checkpoint_every=10 ** 6, densify_every=50,
                      warp=False, prune=False)
    tr = Trainer(views, cfg)
    c = ray_centre(views)
    v0 = views[0]
    off = v0.R.T @ np.array([0.5, 0.0, 0.0])            # 0.5 m sideways in view 0
    params = {"means": torch.tensor(np.stack([c, c + off]), dtype=torch.float32),
              "quats": torch.tensor([[1.0, 0, 0, 0]] * 2),
              "log_scales": torch.log(torch.full((2, 2), 0.005)),
              "logit_opacity": torch.full((2,), 2.0),
              "sh0": torch.zeros(2, 1, 3), "shN": torch.zeros(2, 3, 3)}
    tr.model = Surfels(params, cfg, extent=1.0)
    assert prune_passes.prune_outside_hull(tr.model, tr.views, tr.cfg, min_keep=1) == 1
    assert np.allclose(tr.model.p["means"].detach().numpy()[0], c, atol=1e-6)
    off_cfg = recon_config(**{**flat_values(cfg), "hull_prune": False})
    tr.cfg = off_cfg
    tr.model = Surfels(params, off_cfg, extent=1.0)
    assert prune_passes.prune_outside_hull(tr.model, tr.views, tr.cfg, min_keep=1) == 0
    assert len(tr.model) == 2
    tr2 = Trainer(views, cfg)
    tr2.train()
    its = [e["it"] for e in tr2.events if e["event"] == "hull_prune"]
    assert its == [cfg.iterations]


def test_ssim_equals_a_per_pixel_11x11_window():
    """The separable SSIM equals the 2D 11x11 Gaussian window (sigma 1.5, zero padding) summed
    pixel by pixel; an image against itself scores 1."""
    from sgpose_cli.recon.losses import ssim_map
    g = torch.Generator().manual_seed(0)
    a = torch.rand(13, 17, 3, generator=g, dtype=torch.float64)
    b = (a + 0.2 * torch.rand(13, 17, 3, generator=g, dtype=torch.float64)).clamp(0, 1)
    k = np.exp(-((np.arange(11) - 5) ** 2) / (2 * 1.5 ** 2))
    win = np.outer(k, k) / k.sum() ** 2
    A, B = (np.pad(x.numpy(), ((5, 5), (5, 5), (0, 0))) for x in (a, b))
    mom = lambda z: np.einsum("ij,ijc->c", win, z)   # noqa: E731  window-weighted mean
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    ref = np.zeros((13, 17))
    for y in range(13):
        for x in range(17):
            pa, pb = A[y:y + 11, x:x + 11], B[y:y + 11, x:x + 11]
            mx, my = mom(pa), mom(pb)
            sxx, syy, sxy = mom(pa * pa) - mx ** 2, mom(pb * pb) - my ** 2, mom(pa * pb) - mx * my
            ref[y, x] = np.mean((2 * mx * my + c1) * (2 * sxy + c2)
                                / ((mx ** 2 + my ** 2 + c1) * (sxx + syy + c2)))
    assert np.allclose(ssim_map(a, b).numpy(), ref, atol=1e-12)
    assert torch.allclose(ssim_map(a, a), torch.ones(13, 17, dtype=torch.float64))


def test_ssim_equals_scikit_image():
    """An independent implementation: scikit-image's structural_similarity (Gaussian window,
    sigma 1.5, 11 taps, population covariances, data range 1) gives the same per-pixel map
    wherever its reflect padding and our zero padding see the same window (5 px in)."""
    from skimage.metrics import structural_similarity

    from sgpose_cli.recon.losses import ssim_map
    g = np.random.default_rng(4)
    a = g.random((40, 48, 3))
    b = np.clip(a + 0.3 * g.normal(size=a.shape), 0, 1)
    _, full = structural_similarity(a, b, gaussian_weights=True, sigma=1.5,
                                    use_sample_covariance=False, data_range=1.0,
                                    channel_axis=-1, full=True)
    ours = ssim_map(torch.as_tensor(a), torch.as_tensor(b)).numpy()
    assert np.allclose(ours[5:-5, 5:-5], full.mean(-1)[5:-5, 5:-5], atol=1e-6)
    assert 0.05 < ours.mean() < 0.9          # a real difference, not two identical images


def test_reconstruct_writes_a_turntable_of_the_object(recon_ws):
    import imageio.v3 as iio
    frames = iio.imread(recon_ws / "splats/obj_000001/turntable.gif")
    assert frames.shape[:3] == (36, 160, 160)
    rgb = frames[..., :3].astype(int)
    obj = (rgb < 235).any(-1)                          # not the white background
    share = obj.mean((1, 2))
    assert share.min() > 0.05 and share.max() < 0.9     # the object in every frame, framed
    assert np.abs(rgb[0] - rgb[9]).mean() > 2           # a quarter turn shows another side
