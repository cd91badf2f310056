"""`sgpose select-views` as a step: one unit per object, writing its views file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import dataset_obj_names, load_scene
from sgpose_cli.bop.names import obj_unit
from sgpose_cli.errors import InvalidInputError, UsageError
from sgpose_cli.pipeline.common import StepContext, StepRun, resolve_objs
from sgpose_cli.steps.config import resolve_checked, save_run_config
from sgpose_cli.steps.engine import Unit
from sgpose_cli.views import select as sel
from sgpose_cli.views import views_file
from sgpose_cli.views.views_file import build_views_doc, views_path, write_views


def only_scene(ds: io.BopDataset, split: str) -> int:
    """The split's scene id when it has exactly one (else a usage error asking for --scene)."""
    ids = ds.scene_ids(split)
    if len(ids) != 1:
        raise UsageError(f"{split} has {len(ids)} scenes; choose one with --scene")
    return ids[0]


def select_one(ds: io.BopDataset, split: str, scene, obj_id: int, cfg: sel.SelectViewsConfig,
               out: Path) -> dict[str, Any]:
    """Choose one object's views in a loaded scene; write the views file and its sheet."""
    present = {g["obj_id"] for insts in scene.gt.values() for g in insts}
    if obj_id not in present:
        raise InvalidInputError(scene.gt_path, f"object {obj_id} is not annotated in "
                                               f"scene {scene.scene_id}")
    cands = sel.candidates(scene.gt, scene.gt_info, scene.camera, obj_id)
    chosen, held = sel.select(cands, cfg.n, cfg.strategy, cfg.min_visib, cfg.seed)
    for c in chosen:  # the views reconstruction will read must decode
        io.read_image(ds.rgb_path(split, scene.scene_id, c.im_id))
    doc = build_views_doc(ds, split, scene.scene_id, obj_id, chosen, held, cfg.__dict__)
    write_views(out, doc)
    views_file.contact_sheet(ds.root, doc, out.with_name("views.png"))
    return {"views": [c.im_id for c in chosen], "heldout": len(held),
            "min_visib_fract": min(c.visib_fract for c in chosen),
            "min_pairwise_rotation_deg": round(sel.rotation_spread_deg([c.R for c in chosen]),
                                               2),
            "views_file": str(out)}


def run_select_views(ctx: StepContext, dataset: Path, objs: list[str], cli_values: dict,
                     split: str = "test", scene_id: int | None = None) -> StepRun:
    """Pick the sparse reconstruction views of each object (config: CLI > env > toml)."""
    workspace = ctx.workspace
    cfg = resolve_checked("select-views", sel.SelectViewsConfig(), cli_values, workspace,
                          ctx.log)
    ds = io.BopDataset(dataset)
    scene_id = only_scene(ds, split) if scene_id is None else scene_id
    scene = load_scene(ds, split, scene_id, need_info=True)
    obj_ids = resolve_objs(objs, dataset_obj_names(ds))

    def make_unit(obj_id: int) -> Unit:
        out = views_path(workspace, obj_id)
        return Unit(name=obj_unit(obj_id),
                    params={"dataset": str(ds.root.resolve()), "split": split,
                            "scene": scene_id, **cfg.__dict__},
                    inputs=[scene.gt_path, scene.info_path], outputs=[out],
                    run=lambda: select_one(ds, split, scene, obj_id, cfg, out), seed=cfg.seed)

    results = ctx.engine("select-views").run([make_unit(o) for o in obj_ids])
    if not ctx.dry_run:
        save_run_config(workspace, "select-views", cfg, {"dataset": str(dataset)})
    return StepRun(results, {"views": [str(views_path(workspace, o)) for o in obj_ids]})
