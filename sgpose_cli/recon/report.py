"""Outputs of a reconstruction: splat PLYs (mm), held-out scores, curve and view sheets (PNG)."""

from __future__ import annotations

import io as _io
from pathlib import Path

import numpy as np
import torch

from sgpose_cli.geometry.camera import backproject_pixels
from sgpose_cli.recon import losses
from sgpose_cli.recon.data import View
from sgpose_cli.recon.model import Surfels
from sgpose_cli.recon.render import render
from sgpose_cli.steps.atomic import atomic_write_bytes


@torch.no_grad()
def heldout_scores(model: Surfels, degree: int, views: list[View]) -> dict[str, float]:
    """Mean PSNR / SSIM inside the visible mask and mask IoU (alpha > 0.5) of held-out views."""
    from sgpose_cli.metrics.recon_metrics import mask_iou

    if not views:
        return {}
    ps, ss, ious = [], [], []
    for v in views:
        out = render(model, v, degree)
        img = torch.as_tensor(v.image)
        m = torch.as_tensor(v.mask)
        ps.append(losses.psnr(out["rgb"], img, m))
        ss.append(float(losses.ssim_map(out["rgb"], img)[m].mean()))
        ious.append(mask_iou(out["alpha"].numpy() > 0.5, v.mask, v.ignore))
    return {"heldout_views": len(views), "heldout_psnr": float(np.mean(ps)),
            "heldout_ssim": float(np.mean(ss)), "heldout_mask_iou": float(np.mean(ious))}


@torch.no_grad()
def surface_points(model: Surfels, degree: int, views: list[View]) -> np.ndarray:
    """Rendered surface of the given views: median-depth pixels (alpha > 0.5, inside the mask)
    back-projected into the model frame, mm. This is the geometry the XYZ maps are made of."""
    pts = []
    for v in views:
        out = render(model, v, degree)
        sel = (out["alpha"].numpy() > 0.5) & v.mask & (out["depth_median"].numpy() > 0)
        ys, xs = np.nonzero(sel)
        z = out["depth_median"].numpy()[sel]
        pts.append(backproject_pixels(xs, ys, z, v.K, v.R, v.t) * 1000.0)
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def _png(fig) -> bytes:
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def train_curve(log: list[dict], events: list[dict], path: Path) -> None:
    """Losses, PSNR of the given views and the surfel count against iterations."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [r["it"] for r in log]
    fig, ax = plt.subplots(1, 3, figsize=(15, 3.6))
    for k in ("loss", "image", "geo", "normal"):
        ys = [(r["it"], r[k]) for r in log if k in r]
        if ys:
            ax[0].plot(*zip(*ys), label=k, lw=1)
    ax[0].set_yscale("log")
    ax[0].legend()
    ax[0].set_xlabel("iteration")
    ps = [(r["it"], r["psnr"]) for r in log if "psnr" in r]
    if ps:
        ax[1].plot(*zip(*ps), lw=1)
    ax[1].set_ylabel("PSNR in mask, given views (dB)")
    ax[2].plot(it, [r["surfels"] for r in log])
    ax[2].set_ylabel("surfels")
    colours = {"warp": "r", "floater_prune": "g", "interior_prune": "m"}   # the rest unmarked
    for e in events:
        if e["event"] in colours:
            ax[2].axvline(e["it"], color=colours[e["event"]], lw=0.7)
    fig.tight_layout()
    atomic_write_bytes(path, _png(fig))
    plt.close(fig)


def sheet_row(panels: list[np.ndarray], tile: int) -> np.ndarray:
    """Square crop panels side by side, resized to `tile` px high (native-resolution crops
    differ in size, a sheet needs one row height)."""
    import cv2

    row = np.concatenate(panels, 1)
    if row.shape[0] != tile:
        row = cv2.resize(row, (len(panels) * tile, tile), interpolation=cv2.INTER_AREA)
    return row


@torch.no_grad()
def views_sheet(model: Surfels, degree: int, views: list[View], path: Path, n: int = 5,
                tile: int = 128) -> None:
    """Rows: given view | render | depth | rendered normal, for up to n views (tile px high)."""
    import cv2

    from sgpose_cli.bop.io import write_image

    rows = []
    for v in views[:n]:
        out = render(model, v, degree)
        rgb = (np.clip(out["rgb"].numpy(), 0, 1) * 255).astype(np.uint8)
        gt = (v.image * 255).astype(np.uint8)
        a = out["alpha"].numpy()
        d = out["depth_expected"].numpy()
        m = a > 0.5
        lo, hi = np.percentile(d[m], [2, 98]) if m.any() else (0, 1)
        dn = np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
        dc = cv2.applyColorMap((255 * (1 - dn)).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
        dc[~m] = 0
        nr = out["normal"].numpy()
        nr = nr / np.maximum(np.linalg.norm(nr, axis=-1, keepdims=True), 1e-9)
        nc = ((0.5 - 0.5 * nr) * 255).astype(np.uint8)
        nc[~m] = 0
        rows.append(sheet_row([gt, rgb, dc, nc], tile))
    write_image(path, np.concatenate(rows, 0))
