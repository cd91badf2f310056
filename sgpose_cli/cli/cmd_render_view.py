"""`sgpose render-view`: render one view of a splat PLY into named arrays (and a PNG)."""

from __future__ import annotations

import io as _io
from pathlib import Path

import click
import numpy as np


@click.command("render-view")
@click.option("--model", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Splat PLY (3DGS or 2DGS layout).")
@click.option("--camera", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="JSON with cam_K (9 numbers), width, height.")
@click.option("--pose", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="JSON with BOP cam_R_m2c (9, row-major) and cam_t_m2c (3, mm).")
@click.option("--out", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Output .npz: rgb, alpha, depth, depth_alpha, depth_median, depth_peak, "
                   "normal, distortion, ... (depths in the PLY's units).")
@click.option("--png", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Also write colour | alpha | depth | normal as a PNG.")
def render_view_cmd(model: Path, camera: Path, pose: Path, out: Path, png: Path | None) -> None:
    """Render one view of a splat file: every map of the surfel rasterizer."""
    from sgpose_cli.bop import io
    from sgpose_cli.splat.ply import read_splat_ply
    from sgpose_cli.splat.view import (load_camera_json, load_pose_json, pose_units_warning,
                                       render_view, view_sheet)
    from sgpose_cli.steps.atomic import atomic_write_bytes

    K, w, h = load_camera_json(camera)
    R, t = load_pose_json(pose)
    m = read_splat_ply(model)
    warn = pose_units_warning(m, t)
    if warn:
        click.echo(f"sgpose: warning: {pose}: {warn}", err=True)
    maps = render_view(m, K, w, h, R, t)
    buf = _io.BytesIO()
    np.savez_compressed(buf, **maps)
    atomic_write_bytes(out, buf.getvalue())
    if png is not None:
        io.write_image(png, view_sheet(maps))
    cover = float((maps["alpha"] > 0.5).mean())
    click.echo(f"{out}: {w}x{h}, {len(m.means)} surfels ({m.units}), coverage {cover:.3f}")
