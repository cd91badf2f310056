"""Outputs of a reconstruction: held-out scores, the rendered surface, the training curve and the
view sheet (PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sgpose_cli.geometry.camera import backproject_pixels
from sgpose_cli.recon import losses
from sgpose_cli.recon.data import View
from sgpose_cli.recon.model import Surfels
from sgpose_cli.recon.render import render


@torch.no_grad()
def heldout_scores(model: Surfels, degree: int, views: list[View]) -> dict[str, float]:
    """Mean PSNR / SSIM inside the visible mask and mask IoU (alpha > 0.5) of held-out views."""
    from sgpose_cli.metrics.masks import mask_iou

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


# (colour, line style, label); styles differ so that passes on the same iteration stay visible
EVENT_COLOURS = {"warp": ("r", ":", "synthetic views warped"),
                 "floater_prune": ("g", "-", "floater pruning"),
                 "interior_prune": ("m", "--", "interior pruning")}   # other events unmarked


def train_curve(log: list[dict], events: list[dict], path: Path) -> None:
    """Write train_curve_figure as a PNG."""
    from sgpose_cli.figures import save_figure

    save_figure(train_curve_figure(log, events), path)


def train_curve_figure(log: list[dict], events: list[dict]):
    """Losses, PSNR of the given views and the surfel count against iterations, with the warp
    and pruning milestones marked in every panel and named in a legend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    it = [r["it"] for r in log]
    fig, ax = plt.subplots(1, 3, figsize=(15, 3.8))
    for k in ("loss", "image", "geo", "normal"):
        ys = [(r["it"], r[k]) for r in log if k in r]
        if ys:
            ax[0].plot(*zip(*ys), label=k, lw=1)
    ax[0].set_yscale("log")
    ax[0].set_ylabel("loss terms (log scale)")
    ax[0].legend(fontsize=8)
    ps = [(r["it"], r["psnr"]) for r in log if "psnr" in r]
    if ps:
        ax[1].plot(*zip(*ps), lw=1)
    ax[1].set_ylabel("PSNR in mask, given views (dB)")
    ax[2].plot(it, [r["surfels"] for r in log])
    ax[2].set_ylabel("surfels")
    used = set()
    for e in events:
        if e["event"] in EVENT_COLOURS:
            used.add(e["event"])
            for a in ax:
                c, ls, _ = EVENT_COLOURS[e["event"]]
                a.axvline(e["it"], color=c, ls=ls, lw=1.2, alpha=0.8)
    for a in ax:
        a.set_xlabel("iteration")
    if used:
        ax[2].legend([Line2D([0], [0], color=EVENT_COLOURS[k][0], ls=EVENT_COLOURS[k][1], lw=1.2)
                      for k in sorted(used)], [EVENT_COLOURS[k][2] for k in sorted(used)],
                     fontsize=8)
    fig.tight_layout()
    return fig


def normal_rgb(normal: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Camera-frame normals as colours (0.5 - 0.5 n), black outside the mask."""
    nr = normal / np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-9)
    nc = ((0.5 - 0.5 * nr) * 255).astype(np.uint8)
    nc[~mask] = 0
    return nc


@torch.no_grad()
def views_sheet(model: Surfels, degree: int, views: list[View], path: Path, n: int = 5
                ) -> None:
    """Rows: given view | render | depth about its median (mm) | rendered normal, for up to n
    given views, with column titles and the depth colour bar."""
    from sgpose_cli.figures import Panel, save_grid

    rows, spans = [], []
    for v in views[:n]:
        out = render(model, v, degree)
        m = out["alpha"].numpy() > 0.5
        d = out["depth_expected"].numpy() * 1000.0
        rel = d - (np.median(d[m]) if m.any() else 0.0)
        spans.append(np.percentile(np.abs(rel[m]), 98) if m.any() else 1.0)
        rows.append([Panel((v.image * 255).astype(np.uint8)),
                     Panel((np.clip(out["rgb"].numpy(), 0, 1) * 255).astype(np.uint8)),
                     Panel(rel, cmap="turbo_r", mask=m),
                     Panel(normal_rgb(out["normal"].numpy(), m))])
    span = float(max(spans)) if spans else 1.0
    for r in rows:
        r[2].vmin, r[2].vmax = -span, span
    save_grid(path, rows, ["given view", "render", "depth - median (mm)", "rendered normal"],
              colorbars={2: "depth - median depth (mm)"},
              row_labels=[f"image {v.im_id}" for v in views[:n]])
