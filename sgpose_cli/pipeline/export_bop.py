"""`sgpose export-bop` as a step: one unit, the dataset WORKSPACE/bop/NAME/, built under a
temporary name and renamed once its own checks pass (an interrupted export leaves nothing half
written). The workspace's split is copied, never moved, and hard-linked only with `link`."""

from __future__ import annotations

from pathlib import Path

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import dataset_obj_names
from sgpose_cli.bop.names import check_plain_name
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


def _assemble(tmp: Path, out: Path, ws: Path, split: str, name: str, source: Path | None,
              ids: list[int], objects: dict, syms: dict, docs: list[dict], include_real: bool,
              real_scope: str, layout: str, link: bool) -> dict:
    """Write the export's files under tmp (renamed to out afterwards) and check them."""
    cam_src = source / "camera.json" if source else None
    cam = export.camera_json(io.load_json(cam_src) if cam_src and cam_src.is_file() else None,
                             ws / split)
    io.save_json(tmp / "camera.json", cam)
    names = dataset_obj_names(io.BopDataset(source)) if source else {}
    io.save_json(tmp / "dataset_info.json", {
        "name": name, "source": str(source) if source else None, "xyz_layout": layout,
        "obj_names": {str(v): k for k, v in names.items() if v in ids},
        "note": "models are sgpose reconstructions (point clouds), not CAD"})
    n_files = export.copy_tree(ws / split, tmp / split, link)
    export.copy_tree(ws / "xyz_crop" / split, io.xyz_root(tmp, split, layout), link)
    n_coco = export.write_coco(tmp / split, name, ids)
    info = export.write_models(tmp, objects, syms)
    checks = {split: export.check_split(tmp, split, io.xyz_root(tmp, split, layout))}
    real = None
    if include_real and docs:
        from sgpose_cli.generate.real_split import write_real_split
        real = write_real_split(tmp, docs, objects, real_scope,
                                depth_scale=cam.get("depth_scale", 1.0), xyz_layout=layout)
        if real["images"]:
            export.write_coco(tmp / "train_real", name, ids)
            checks["train_real"] = export.check_split(tmp, "train_real",
                                                      io.xyz_root(tmp, "train_real", layout))
    from sgpose_cli.generate.gdrnpp_files import write_gdrnpp_folder
    K = io.load_scene_camera(next((ws / split).glob("[0-9]*/scene_camera.json")))
    scenes = lambda d: sorted(int(p.name) for p in d.glob("[0-9]*") if p.is_dir())  # noqa: E731
    write_gdrnpp_folder(tmp / "gdrnpp", out, name, {v: k for k, v in names.items()}, info,
                        next(iter(K.values()))["cam_K"].tolist(),
                        (int(cam.get("width", 640)), int(cam.get("height", 480))),
                        scenes(tmp / split),
                        scenes(tmp / "train_real") if (tmp / "train_real").is_dir() else [])
    return {"files": n_files, "coco_annotations": n_coco, "checks": checks, "train_real": real,
            "xyz_layout": layout, "depth_scale": cam.get("depth_scale"),
            "diameters_mm": {str(o): round(v["diameter"], 2) for o, v in info.items()}}


def run_export_bop(ctx: StepContext, name: str | None = None, symmetries: Path | None = None,
                   include_real: bool = False, split: str = "train_pbr",
                   real_scope: str = "free", layout: str = "gdrnpp",
                   link: bool = False) -> StepRun:
    """Assemble WORKSPACE/bop/NAME/ from the rendered split and the reconstructions; layout:
    where the XYZ crops go (`io.XYZ_LAYOUTS`); link: hard-link the split instead of copying."""
    ws = ctx.workspace
    check_plain_name(split, "--split")
    if name is not None:
        check_plain_name(name, "--name")
    src = ws / split
    ids = split_objects(src)
    syms = export.load_symmetries(symmetries) if symmetries is not None else {}
    unknown = sorted(set(syms) - set(ids))
    if unknown:
        raise InvalidInputError(symmetries, f"names objects the export lacks (it holds {ids})",
                                key=str(unknown[0]))
    docs = [load_views(views_path(ws, o)) for o in ids if views_path(ws, o).is_file()]
    source = Path(docs[0]["dataset"]) if docs else None
    name = name or (source.name if source else "sgpose")
    out = ws / "bop" / name
    objects = {o: load_object(ws, o) for o in ids}
    inputs = sorted(src.glob("[0-9]*/scene_gt.json")) + [o.path for o in objects.values()] + \
        ([symmetries] if symmetries is not None else [])

    def run() -> dict:
        with atomic_dir(out) as tmp:
            return _assemble(tmp, out, ws, split, name, source, ids, objects, syms, docs,
                             include_real, real_scope, layout, link)

    unit = Unit(name, {"split": split, "objects": ids, "symmetries": as_path(symmetries),
                       "include_real": include_real, "layout": layout, "link": link,
                       **({"real_scope": real_scope} if include_real else {})}, inputs,
                [out / "dataset_info.json", out / "models" / "models_info.json",
                 *(out / split / p.parent.name / "scene_gt.json"
                   for p in sorted(src.glob("[0-9]*/scene_gt.json")))], run)
    results = ctx.engine("export-bop").run([unit])
    return StepRun(results, {"dataset": str(out)})
