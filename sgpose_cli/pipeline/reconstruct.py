"""`sgpose reconstruct` as a step: one unit per object, resumable from its checkpoint; with
an eval model, the GT-mesh scores are added to metrics.json after training."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from sgpose_cli import devices
from sgpose_cli.bop.names import obj_unit
from sgpose_cli.errors import InvalidInputError, UsageError
from sgpose_cli.pipeline.common import StepContext, StepRun, resolve_objs
from sgpose_cli.recon.checkpoint import ckpt_path, resume_iteration
from sgpose_cli.recon.config import ReconConfig
from sgpose_cli.recon.config import preset as make_preset
from sgpose_cli.recon.run import ReconResult, reconstruct, write_metrics
from sgpose_cli.steps.config import resolve_checked, save_run_config
from sgpose_cli.steps.engine import Unit
from sgpose_cli.views.views_file import load_views, views_path, workspace_obj_names

SUMMARY_KEYS = ("surfels", "train_minutes", "heldout_psnr", "heldout_mask_iou")
MIN_SURFELS_OUT = 16   # fewer in a finished model means the run broke


def splat_dir(workspace: Path, obj_id: int) -> Path:
    """Where an object's reconstruction is written: splats/obj_XXXXXX/."""
    return Path(workspace) / "splats" / obj_unit(obj_id)


def summary(metrics: dict) -> dict[str, Any]:
    """The figures a unit reports: counts, time, held-out scores and, when scored, accuracy."""
    keep = {k: metrics[k] for k in SUMMARY_KEYS if k in metrics}
    if "pointcloud" in metrics:
        keep.update(metrics["pointcloud"])
        keep.update({f"surface_{k}": v for k, v in metrics["surface"].items()})
    return keep


def score(res: ReconResult, eval_model: Path) -> dict:
    """Add the GT-mesh scores (read for scoring only) to a finished reconstruction."""
    from sgpose_cli.metrics.recon_eval import score_reconstruction

    res.metrics.update(score_reconstruction(res.model, res.degree, res.views, eval_model,
                                            res.out_dir / "depth_error.png"))
    write_metrics(res.out_dir, res.metrics)
    return res.metrics


def splat_problems(path: Path) -> list[str]:
    """What makes a written splat PLY unusable: unreadable, too few surfels, non-finite values."""
    from sgpose_cli.splat.ply import read_splat_ply

    try:
        m = read_splat_ply(path)
    except (OSError, ValueError, InvalidInputError) as e:
        return [f"{path.name} cannot be read back: {e}"]
    if len(m.means) < MIN_SURFELS_OUT:
        return [f"{path.name} has {len(m.means)} surfels (fewer than {MIN_SURFELS_OUT})"]
    for name in ("means", "scales", "quats", "opacities", "sh"):
        v = getattr(m, name).reshape(len(m.means), -1)
        bad = int((~np.isfinite(v)).any(1).sum())
        if bad:
            return [f"{path.name}: {bad} of {len(m.means)} surfels have non-finite {name}"]
    return []


def object_ids(workspace: Path, objs: list[str]) -> list[int]:
    """Ids of the requested objects from the names the workspace's views files' datasets
    define; a name no views file defines says which command writes one."""
    names = workspace_obj_names(workspace)
    try:
        return resolve_objs(objs, names)
    except UsageError:
        if names:
            raise
        raise UsageError(f"no views file in {Path(workspace) / 'views'} defines object names: "
                         f"run `sgpose select-views --dataset DIR --obj {objs[0]}` first, or "
                         "give an id such as 1 or obj_000001") from None


def run_reconstruct(ctx: StepContext, objs: list[str], cli_values: dict[str, Any],
                    preset: str = "cpu", views_file: Path | None = None,
                    eval_model: Path | None = None, compact_ply: bool = False) -> StepRun:
    """Reconstruct each object from its views file (config: CLI > env > sgpose.toml > preset)."""
    ws = ctx.workspace
    cfg: ReconConfig = resolve_checked("reconstruct", make_preset(preset), cli_values, ws,
                                       ctx.log)
    dev = devices.resolve_device(cfg.device)
    cfg = dataclasses.replace(cfg, device=str(dev))      # the resolved device, as a value
    obj_ids = object_ids(ws, objs)
    if views_file is not None and len(obj_ids) > 1:
        raise UsageError("--views names one object's views file; give one --obj")
    if eval_model is not None and not Path(eval_model).is_file():
        raise InvalidInputError(eval_model, "eval model (GT mesh) not found")

    def make_unit(obj_id: int) -> Unit:
        vf = Path(views_file or views_path(ws, obj_id))
        out = splat_dir(ws, obj_id)
        name = obj_unit(obj_id)

        def run() -> dict:
            if not vf.is_file():
                raise InvalidInputError(vf, f"views file of {name} is missing: `sgpose "
                                            f"select-views --obj {obj_id}` writes it")
            res = reconstruct(load_views(vf), out, cfg, lambda rec: ctx.progress(
                f"reconstruct {name}", rec["it"], cfg.iterations,
                f"loss {rec['loss']:.4f} "
                + (f"psnr {rec['psnr']:.1f}" if "psnr" in rec else "warped view")
                + f" surfels {rec['surfels']}"), ply_sh_degree=None if compact_ply else 3,
                              device=dev)
            return {"device": devices.describe(dev),
                    **summary(score(res, eval_model) if eval_model is not None else res.metrics)}

        def note() -> str:
            it = 0 if ctx.force else resume_iteration(ckpt_path(out), cfg)
            return (f"resuming {name} at iteration {it}/{cfg.iterations} from "
                    f"{ckpt_path(out)}") if it else ""

        return Unit(name=name, params={**devices.hashed(dataclasses.asdict(cfg)),
                                       "views": str(vf.resolve()),
                                       "eval_model": str(eval_model),
                                       "compact_ply": compact_ply},
                    inputs=[vf], outputs=[out / "point_cloud.ply", out / "metrics.json"],
                    run=run, seed=cfg.seed, note=note,
                    verify=lambda: splat_problems(out / "point_cloud.ply"))

    eng = ctx.engine("reconstruct")
    if ctx.force and not ctx.dry_run:   # a forced run starts over instead of resuming
        for o in eng.mine(obj_ids):      # this shard's objects only
            ckpt_path(splat_dir(ws, o)).unlink(missing_ok=True)
    results = eng.run([make_unit(o) for o in obj_ids])
    if not ctx.dry_run:
        save_run_config(ws, "reconstruct", cfg)
    return StepRun(results, {"splats": [str(splat_dir(ws, o)) for o in obj_ids]})
