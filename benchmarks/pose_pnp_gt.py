"""Patch-PnP alone on ground-truth correspondences: how fast the rotation / translation head
learns when its input (normalised XYZ inside the visible mask, 2D coordinates, one-hot surface
regions) is exact, so a slow rotation in full training can be told apart from a head that
cannot learn. ROIs come from an exported dataset's train_pbr (dynamic zoom-in, no image
needed), cached once; the held-out ROIs are other instances. Prints the held-out rotation
error, centre and depth errors along the run for each point-matching weight (GDRNPP's 1 as the
baseline), with exact XYZ and with noise (uniform, +-noise of the box) as a stand-in for
predicted maps.
Run: .venv/bin/python benchmarks/pose_pnp_gt.py --dataset WS/bop/NAME [--rois 2000]
     [--iterations 1500] [--noise 0,0.1] [--pm-weight 1,10] [--lr LR]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
from _common import peak_rss_mib

import torch
import torch.nn.functional as F

from sgpose_cli.geometry.rotations import geodesic_deg
from sgpose_cli.pose.config import PoseConfig
from sgpose_cli.pose.data import (RoiBatch, RoiDataset, index_instances, load_models,
                                  read_models_info)
from sgpose_cli.pose.losses import point_matching, predicted_pose, site_losses
from sgpose_cli.pose.net import PatchPnP


def roi_cache(ds: RoiDataset, idx: list[int], seed: int) -> RoiBatch:
    """The targets of ROIs idx (one zoom-in each) stacked as tensors, without the images
    (Patch-PnP alone never sees them; they would fill the memory)."""
    rng = np.random.default_rng(seed)
    no_img = np.zeros(0, np.float32)
    return RoiBatch.stack([dataclasses.replace(ds.sample(i, rng), roi=no_img) for i in idx])


def pnp_input(b: RoiBatch, regions: int, noise: float, gen: torch.Generator) -> tuple:
    """(xyz, coord2d, region logits) as Patch-PnP sees them, from exact targets."""
    vis = b.gt_vis[:, None].float()
    xyz = b.gt_xyz
    if noise > 0:
        xyz = xyz + noise * (2 * torch.rand(xyz.shape, generator=gen) - 1)
    logits = 10.0 * F.one_hot(b.gt_region, regions + 1).permute(0, 3, 1, 2).float()
    return xyz * vis, b.coord2d, logits


def errors(out: dict, b: RoiBatch) -> tuple[float, float, float]:
    """Mean rotation (deg), centre (px of the box) and depth (mm) errors of a batch."""
    R, t = predicted_pose(out, b)
    rot = geodesic_deg(R.numpy(), b.gt_R.numpy()).mean()
    dc = (out["out_site"][:, :2] - b.gt_site[:, :2]).abs().mean()
    dz = 1000 * (t[:, 2] - b.gt_t[:, 2]).abs().mean()
    return float(rot), float(dc), float(dz)


def train(train_b: RoiBatch, val_b: RoiBatch, models: dict, classes: list[int], cfg: PoseConfig,
          iterations: int, noise: float, seed: int = 0) -> list[tuple]:
    """Train a fresh Patch-PnP on the cached ROIs; returns (it, rot, centre, depth) rows."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    net = PatchPnP(cfg.regions, cfg.pnp_ch, tuple(cfg.fc), cfg.in_res // 4)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    pts = {o: torch.as_tensor(m.points, dtype=torch.float32) for o, m in models.items()}
    syms = {o: torch.as_tensor(m.symmetries, dtype=torch.float32) for o, m in models.items()}
    n, rows = len(train_b), []
    for it in range(1, iterations + 1):
        sel = torch.randint(0, n, (cfg.batch,), generator=gen)
        b = train_b.select(sel)
        rot6d, site = net(*pnp_input(b, cfg.regions, noise, gen))
        objs = [classes[c] for c in b.cls.tolist()]
        R, _ = predicted_pose({"out_rot6d": rot6d, "out_site": site}, b)
        pm = point_matching(R, b.gt_R, torch.stack([pts[o] for o in objs]),
                            [syms[o] for o in objs])
        loss = cfg.pm_weight * pm + sum(site_losses(site, b.gt_site).values())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if it % max(1, iterations // 6) == 0 or it == iterations:
            with torch.no_grad():
                rot6d, site = net(*pnp_input(val_b, cfg.regions, noise, gen))
                rows.append((it, *errors({"out_rot6d": rot6d, "out_site": site}, val_b)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--rois", type=int, default=2000)
    ap.add_argument("--val", type=int, default=300)
    ap.add_argument("--iterations", type=int, default=1500)
    ap.add_argument("--noise", default="0,0.1", help="comma-separated XYZ noise levels")
    ap.add_argument("--pm-weight", default="1,10",
                    help="comma-separated point-matching weights (1, GDRNPP's, is the baseline)")
    ap.add_argument("--lr", type=float, default=None, help="[the lite preset's]")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    cfg = PoseConfig()
    cfg.lr = cfg.lr if a.lr is None else a.lr
    classes = sorted(read_models_info(a.dataset)[1])
    models = load_models(a.dataset, classes, cfg.regions)
    items = index_instances(a.dataset, ["train_pbr"], classes)
    order = np.random.default_rng(0).permutation(len(items))
    ds = RoiDataset(a.dataset, items, models, classes, cfg.in_res, aug=True)
    t0 = time.perf_counter()
    train_b = roi_cache(ds, order[:a.rois].tolist(), 1)
    val_b = roi_cache(ds, order[a.rois:a.rois + a.val].tolist(), 2)
    print(f"{a.dataset}: {a.rois} training ROIs, {a.val} held out, cached in "
          f"{time.perf_counter() - t0:.0f} s; lite Patch-PnP, batch {cfg.batch}, lr {cfg.lr}")
    for w, noise in ((float(w), float(x)) for w in a.pm_weight.split(",")
                     for x in a.noise.split(",")):
        cfg.pm_weight = w
        t0 = time.perf_counter()
        rows = train(train_b, val_b, models, classes, cfg, a.iterations, noise)
        print(f"\npm_weight {w:g}, XYZ noise +-{noise:.2f} of the box "
              f"({time.perf_counter() - t0:.0f} s)")
        print(f"{'iteration':>10}{'rot deg':>10}{'centre':>10}{'depth mm':>10}")
        for it, r, c, z in rows:
            print(f"{it:>10}{r:>10.1f}{c:>10.3f}{z:>10.1f}")
    print(f"peak RSS {peak_rss_mib() / 1024:.2f} GiB")


if __name__ == "__main__":
    main()
