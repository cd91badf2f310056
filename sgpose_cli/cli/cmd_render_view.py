"""`sgpose render-view`: render one view of a splat PLY into named arrays (and a PNG)."""

from __future__ import annotations

import io as _io
import json
import sys
from pathlib import Path

import click
import numpy as np

from sgpose_cli.cli.common import AppContext, workspace_option


@click.command("render-view", short_help="Render one view of a splat PLY.",
               epilog="Example: sgpose render-view --model "
               "ws/splats/obj_000001/point_cloud.ply --camera cam.json --pose pose.json "
               "--out view.npz --png view.png")
@click.option("--model", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Splat PLY (3DGS or 2DGS layout, any SH degree).")
@click.option("--units", type=click.Choice(["auto", "mm", "m"]), default="auto",
              show_default=True, help="Units of the PLY: auto = its sgpose comment, else "
                                      "inferred from its extent (with a warning).")
@click.option("--camera", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="JSON with cam_K (9 numbers), width, height.")
@click.option("--pose", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="JSON with BOP cam_R_m2c (9, row-major) and cam_t_m2c (3, mm).")
@click.option("--out", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Output .npz: rgb, alpha, depth, depth_alpha, depth_median, depth_peak, "
                   "normal, distortion, ... (depths in the PLY's units).")
@click.option("--png", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Also write labelled colour | alpha | depth | normal panels as a PNG.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document on stdout.")
@workspace_option
@click.pass_obj
def render_view_cmd(app: AppContext, model: Path, units: str, camera: Path, pose: Path,
                    out: Path, png: Path | None, as_json: bool) -> None:
    """Render one view of a splat file: every map of the surfel rasterizer."""
    from sgpose_cli.splat.ply import read_splat_ply
    from sgpose_cli.splat.view import (load_camera_json, load_pose_json, pose_units_warning,
                                       render_view, save_view_sheet)
    from sgpose_cli.steps.atomic import atomic_write_bytes

    K, w, h = load_camera_json(camera)
    R, t = load_pose_json(pose)
    m = read_splat_ply(model, units=None if units == "auto" else units)
    if m.units_source.startswith("inferred"):
        app.log(f"warning: {model}: no units comment; {m.units} {m.units_source}")
    warn = pose_units_warning(m, t)
    if warn:
        app.log(f"warning: {pose}: {warn}")
    maps = render_view(m, K, w, h, R, t)
    buf = _io.BytesIO()
    np.savez_compressed(buf, **maps)
    atomic_write_bytes(out, buf.getvalue())
    if png is not None:
        save_view_sheet(maps, png, m.units)
    cover = float((maps["alpha"] > 0.5).mean())
    if as_json:
        sys.stdout.write(json.dumps({"status": "ok", "out": str(out), "png": str(png) if png
                                     else None, "width": w, "height": h,
                                     "surfels": len(m.means), "units": m.units,
                                     "units_source": m.units_source, "coverage": cover,
                                     "maps": sorted(maps)}) + "\n")
        return
    click.echo(f"{out}: {w}x{h}, {len(m.means)} surfels ({m.units}), coverage {cover:.3f}")
