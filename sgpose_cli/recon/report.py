"""Outputs of a reconstruction: splat PLYs (mm), held-out scores, curve and view sheets (PNG)."""

from __future__ import annotations

import io as _io
from pathlib import Path

import numpy as np
import torch

from sgpose_cli.geometry.camera import backproject_pixels
from sgpose_cli.recon import losses
from sgpose_cli.recon.data import View
from sgpose_cli.recon.trainer import Trainer, render
from sgpose_cli.steps.atomic import atomic_write_bytes


@torch.no_grad()
def heldout_scores(tr: Trainer, views: list[View]) -> dict[str, float]:
    """Mean PSNR / SSIM inside the visible mask and mask IoU (alpha > 0.5) of held-out views."""
    from sgpose_cli.metrics.recon_metrics import mask_iou

    if not views:
        return {}
    ps, ss, ious = [], [], []
    for v in views:
        out = render(tr.model, v, tr.degree(tr.it))
        img = torch.as_tensor(v.image)
        m = torch.as_tensor(v.mask)
        ps.append(losses.psnr(out["rgb"], img, m))
        ss.append(float(losses.ssim_map(out["rgb"], img)[m].mean()))
        ious.append(mask_iou(out["alpha"].numpy() > 0.5, v.mask, v.ignore))
    return {"heldout_views": len(views), "heldout_psnr": float(np.mean(ps)),
            "heldout_ssim": float(np.mean(ss)), "heldout_mask_iou": float(np.mean(ious))}


@torch.no_grad()
def surface_points(tr: Trainer, views: list[View]) -> np.ndarray:
    """Rendered surface of the given views: median-depth pixels (alpha > 0.5, inside the mask)
    back-projected into the model frame, mm. This is the geometry the XYZ maps are made of."""
    pts = []
    for v in views:
        out = render(tr.model, v, tr.degree(tr.it))
        sel = (out["alpha"].numpy() > 0.5) & v.mask & (out["depth_median"].numpy() > 0)
        ys, xs = np.nonzero(sel)
        z = out["depth_median"].numpy()[sel]
        pts.append(backproject_pixels(xs, ys, z, v.K, v.R, v.t) * 1000.0)
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def _png(fig) -> bytes:
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def train_curve(tr: Trainer, path: Path) -> None:
    """Losses, PSNR of the given views and the surfel count against iterations."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = tr.log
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
    for e in tr.events:
        if e["event"] in colours:
            ax[2].axvline(e["it"], color=colours[e["event"]], lw=0.7)
    fig.tight_layout()
    atomic_write_bytes(path, _png(fig))
    plt.close(fig)


def _sheet_row(panels: list[np.ndarray], tile: int) -> np.ndarray:
    """Square crop panels side by side, resized to `tile` px high (native-resolution crops
    differ in size, a sheet needs one row height)."""
    import cv2

    row = np.concatenate(panels, 1)
    if row.shape[0] != tile:
        row = cv2.resize(row, (len(panels) * tile, tile), interpolation=cv2.INTER_AREA)
    return row


@torch.no_grad()
def views_sheet(tr: Trainer, views: list[View], path: Path, n: int = 5, tile: int = 128
                ) -> None:
    """Rows: given view | render | depth | rendered normal, for up to n views (tile px high)."""
    import cv2

    from sgpose_cli.bop.io import write_image

    rows = []
    for v in views[:n]:
        out = render(tr.model, v, tr.degree(tr.it))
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
        rows.append(_sheet_row([gt, rgb, dc, nc], tile))
    write_image(path, np.concatenate(rows, 0))


def _diverging(e: np.ndarray, valid: np.ndarray, span: float) -> np.ndarray:
    """Blue (negative) - white - red (positive) colours of e / span, black where not valid."""
    t = np.clip(e / span, -1.0, 1.0)[..., None]
    white = np.ones(3)
    rgb = np.where(t > 0, white + t * (np.array([0.8, 0.0, 0.0]) - white),
                   white - t * (np.array([0.0, 0.2, 0.9]) - white))
    rgb[~valid] = 0.0
    return (rgb * 255).astype(np.uint8)


@torch.no_grad()
def depth_error_report(tr: Trainer, views: list[View], gt_depths: list[np.ndarray],
                       path: Path | None = None, n: int = 5, tile: int = 128,
                       span_mm: float = 10.0) -> dict[str, float]:
    """Rendered median depth minus a reference depth (mm) over the given views' pixels with
    alpha > 0.5 inside the mask where the reference exists: signed median, median |error|,
    shares within 1 / 3 / 5 mm; the sheet (given view | error, blue = rendered surface in
    front, red = behind, saturating at span_mm) goes to `path`. The reference depth (mm) comes
    from the caller (the GT mesh when scoring), so this module never reads a mesh."""
    from sgpose_cli.bop.io import write_image

    errs, rows = [], []
    for i, (v, g) in enumerate(zip(views, gt_depths)):
        out = render(tr.model, v, tr.degree(tr.it))
        d = out["depth_median"].numpy() * 1000.0
        ok = (out["alpha"].numpy() > 0.5) & v.mask & (g > 0) & (d > 0)
        e = np.where(ok, d - g, 0.0)
        errs.append(e[ok])
        if path is not None and i < n:
            rows.append(_sheet_row([(v.image * 255).astype(np.uint8),
                                    _diverging(e, ok, span_mm)], tile))
    if path is not None and rows:
        write_image(path, np.concatenate(rows, 0))
    e = np.concatenate(errs) if errs else np.zeros(0)
    if not len(e):
        return {}
    a = np.abs(e)
    return {"pixels": int(len(e)), "median_signed_mm": float(np.median(e)),
            "median_abs_mm": float(np.median(a)), **{f"within_{k}mm": float(np.mean(a < k))
                                                     for k in (1, 3, 5)}}
