"""PNG figures of image panels: a grid with column titles, optional row labels and colour bars
with their units (matplotlib, Agg backend), written atomically."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sgpose_cli.steps.atomic import atomic_write_bytes


@dataclass
class Panel:
    """One cell: an RGB image (h,w,3 uint8), or a scalar map drawn with a colour map; `mask`
    (h,w bool) blacks out pixels without a value."""

    image: np.ndarray
    cmap: str | None = None
    vmin: float | None = None
    vmax: float | None = None
    mask: np.ndarray | None = None


def crop_box(mask: np.ndarray, margin: float = 0.15, min_side: int = 32
             ) -> tuple[slice, slice]:
    """Row and column slices of the mask's bounding box grown by `margin` of its size (the
    whole image when the mask is empty)."""
    if not mask.any():
        return slice(None), slice(None)
    ys, xs = np.nonzero(mask)
    h, w = mask.shape
    side = max(ys.max() - ys.min(), xs.max() - xs.min(), min_side) * (1 + 2 * margin)
    cy, cx = 0.5 * (ys.min() + ys.max()), 0.5 * (xs.min() + xs.max())
    y0, x0 = int(max(0, cy - side / 2)), int(max(0, cx - side / 2))
    return slice(y0, int(min(h, cy + side / 2 + 1))), slice(x0, int(min(w, cx + side / 2 + 1)))


def save_figure(fig, path: Path, dpi: int = 90) -> None:
    """Write a matplotlib figure as a PNG atomically and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def save_grid(path: Path, rows: list[list[Panel]], titles: list[str],
              colorbars: dict[int, str] | None = None, row_labels: list[str] | None = None,
              tile_in: float = 2.2, dpi: int = 100) -> None:
    """Write the panels as a grid (rows x len(titles)); colorbars: column -> label (unit)."""
    save_figure(grid_figure(rows, titles, colorbars, row_labels, tile_in), path, dpi)


def grid_figure(rows: list[list[Panel]], titles: list[str],
                colorbars: dict[int, str] | None = None, row_labels: list[str] | None = None,
                tile_in: float = 2.2):
    """The matplotlib figure of `save_grid`."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, m = len(rows), len(titles)
    bar_in = 0.95 if colorbars else 0.0        # room for horizontal colour bars below
    height = tile_in * n + 0.4 + bar_in
    fig, axes = plt.subplots(n, m, figsize=(tile_in * m + 0.3, height), squeeze=False)
    last = {}
    for i, row in enumerate(rows):
        for j, p in enumerate(row):
            ax = axes[i][j]
            img = p.image
            if p.cmap is not None:
                img = np.ma.masked_where(~p.mask, img) if p.mask is not None else img
                cm = matplotlib.colormaps[p.cmap].with_extremes(bad="black")
                last[j] = ax.imshow(img, cmap=cm, vmin=p.vmin, vmax=p.vmax)
            else:
                ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(titles[j], fontsize=9)
            if j == 0 and row_labels:
                ax.set_ylabel(row_labels[i], fontsize=8)
    fig.tight_layout(rect=(0, bar_in / height, 1, 1))
    for j, label in (colorbars or {}).items():
        if j in last:   # under its column, as wide as the column
            box = axes[-1][j].get_position()
            cax = fig.add_axes((box.x0, 0.45 / height, box.width, 0.12 / height))
            fig.colorbar(last[j], cax=cax, orientation="horizontal", label=label)
    return fig
