"""`sgpose export-bop` as a step: one unit, the dataset WORKSPACE/bop/NAME/, built under a
temporary name and renamed once its own checks pass (an interrupted export leaves nothing half
written; the workspace's split is only linked, never moved)."""

from __future__ import annotations

from pathlib import Path

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import dataset_obj_names
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.generate import export
from sgpose_cli.pipeline.common import StepContext, StepRun, as_path
from sgpose_cli.splat.object_gaussian import load_object
from sgpose_cli.steps.atomic import atomic_dir
from sgpose_cli.steps.engine import Unit
from sgpose_cli.views.views_file import load_views, views_path


def split_objects(split_dir: Path) -> list[int]:
    """Object ids annotated in a rendered split (exit 3 when it has no chunk)."""
    chunks = sorted(p for p in split_dir.glob("[0-9]*") if (p / "scene_gt.json").is_file())
    if not chunks:
        raise InvalidInputError(split_dir, "no rendered chunk: `sgpose render-occluded` "
                                           "writes them")
    ids = {g["obj_id"] for c in chunks for insts in io.load_scene_gt(c / "scene_gt.json").values()
           for g in insts}
    return sorted(ids)


def run_export_bop(ctx: StepContext, name: str | None = None, symmetries: Path | None = None,
                   include_real: bool = False, split: str = "train_pbr",
                   real_scope: str = "free") -> StepRun:
    """Assemble WORKSPACE/bop/NAME/ from the rendered split and the reconstructions."""
    ws = ctx.workspace
    src = ws / split
    ids = split_objects(src)
    syms = export.load_symmetries(symmetries) if symmetries is not None else {}
    docs = [load_views(views_path(ws, o)) for o in ids if views_path(ws, o).is_file()]
    source = Path(docs[0]["dataset"]) if docs else None
    name = name or (source.name if source else "sgpose")
    out = ws / "bop" / name
    objects = {o: load_object(ws, o) for o in ids}
    inputs = sorted(src.glob("[0-9]*/scene_gt.json")) + [o.path for o in objects.values()] + \
        ([symmetries] if symmetries is not None else [])

    def run() -> dict:
        with atomic_dir(out) as tmp:
            cam = source / "camera.json" if source else None
            if cam is not None and cam.is_file():
                io.save_json(tmp / "camera.json", io.load_json(cam))
            names = dataset_obj_names(io.BopDataset(source)) if source else {}
            io.save_json(tmp / "dataset_info.json", {
                "name": name, "source": str(source) if source else None,
                "obj_names": {str(v): k for k, v in names.items() if v in ids},
                "note": "models are sgpose reconstructions (point clouds), not CAD"})
            n_files = export.link_tree(src, tmp / split)
            export.link_tree(ws / "xyz_crop" / split, tmp / "xyz_crop" / split)
            n_coco = export.write_coco(tmp / split, name, ids)
            info = export.write_models(tmp, objects, syms)
            checks = {split: export.check_split(tmp, split, tmp / "xyz_crop" / split)}
            real = None
            if include_real and docs:
                from sgpose_cli.generate.real_split import write_real_split
                real = write_real_split(tmp, docs, objects, real_scope)
                if real["images"]:
                    export.write_coco(tmp / "train_real", name, ids)
                    checks["train_real"] = export.check_split(tmp, "train_real",
                                                              tmp / "xyz_crop" / "train_real")
        return {"files": n_files, "coco_annotations": n_coco, "checks": checks,
                "train_real": real,
                "diameters_mm": {str(o): round(v["diameter"], 2) for o, v in info.items()}}

    unit = Unit(name, {"split": split, "objects": ids, "symmetries": as_path(symmetries),
                       "include_real": include_real,
                       **({"real_scope": real_scope} if include_real else {})}, inputs,
                [out / "dataset_info.json", out / "models" / "models_info.json"], run)
    results = ctx.engine("export-bop").run([unit])
    return StepRun(results, {"dataset": str(out)})
