"""`sgpose masks` as a step: one unit per scene, masks and gt_info from the GT meshes (the one
step besides scoring and the example that reads meshes: it serves datasets that lack masks)."""

from __future__ import annotations

from pathlib import Path

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import load_models_info_checked, load_scene
from sgpose_cli.meshrender.dataset_masks import MasksConfig, scene_masks
from sgpose_cli.pipeline.common import StepContext, StepRun
from sgpose_cli.steps.config import resolve_checked, save_run_config
from sgpose_cli.steps.engine import Unit


def output_dataset(ctx: StepContext, dataset: Path, out: Path | None) -> io.BopDataset:
    """Where masks go: the dataset itself, or a symlinked mirror of it (not made in a dry run)."""
    if out is None:
        return io.BopDataset(dataset)
    if ctx.dry_run:
        return io.BopDataset(out, must_exist=False)
    return io.BopDataset(io.mirror_dataset(dataset, out))


def run_masks(ctx: StepContext, dataset: Path, cli_values: dict, split: str = "test",
              scenes: list[int] | None = None, out: Path | None = None) -> StepRun:
    """Render mask/, mask_visib/ and fill or check scene_gt_info.json per scene."""
    cfg = resolve_checked("masks", MasksConfig(), cli_values, ctx.workspace, ctx.log)
    ds = io.BopDataset(dataset)
    out_ds = output_dataset(ctx, dataset, out)
    scene_ids = list(dict.fromkeys(scenes)) if scenes else ds.scene_ids(split)
    loaded = {s: load_scene(ds, split, s) for s in scene_ids}
    obj_ids = {g["obj_id"] for sc in loaded.values() for insts in sc.gt.values() for g in insts}
    load_models_info_checked(ds, obj_ids)
    model_paths = {o: ds.model_path(o) for o in sorted(obj_ids)}
    models: dict[int, io.Model] = {}

    def make_unit(sid: int) -> Unit:
        sc = loaded[sid]

        def run() -> dict:
            if not models:
                models.update({o: io.load_ply(p) for o, p in model_paths.items()})
            done = [0]

            def advance(k: int) -> None:
                done[0] += k
                ctx.progress(f"masks {sid:06d}", done[0], len(sc.gt), "")
            return scene_masks(ds, out_ds, split, sc, models, force=ctx.force,
                               backend=cfg.backend, progress=advance)

        sd = out_ds.scene_dir(split, sid)
        return Unit(name=f"{ds.root.name}-{split}-{sid:06d}",
                    params={"dataset": str(ds.root.resolve()), "out": str(out_ds.root.resolve()),
                            "split": split, "scene": sid, "backend": cfg.backend},
                    inputs=[sc.gt_path, ds.scene_file(split, sid, "scene_camera.json"),
                            *model_paths.values()],
                    outputs=[sd / "mask", sd / "mask_visib", sd / "scene_gt_info.json"],
                    run=run)

    results = ctx.engine("masks").run([make_unit(s) for s in scene_ids])
    if not ctx.dry_run:
        save_run_config(ctx.workspace, "masks", cfg, {"dataset": str(dataset), "split": split})
    return StepRun(results, {"dataset": str(out_ds.root)})
