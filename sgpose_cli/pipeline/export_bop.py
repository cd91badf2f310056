"""`sgpose export-bop` as a step: one unit, the dataset WORKSPACE/bop/NAME/, built under a
temporary name and renamed once its own checks pass (an interrupted export leaves nothing half
written). The workspace's split is copied, never moved, and hard-linked only with `link`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import dataset_obj_names
from sgpose_cli.bop.names import check_plain_name
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.generate import export
from sgpose_cli.pipeline.common import StepContext, StepRun, as_path
from sgpose_cli.splat.object_gaussian import ObjectGaussian, load_object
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


@dataclass
class ExportPlan:
    """What one export writes: from the workspace `ws`'s rendered `split` and reconstructions
    of `ids` (`objects`), the dataset `name` (views from `source`), with the user's
    symmetries, the real views of `docs` when include_real, XYZ crops under `layout`."""

    ws: Path
    split: str
    name: str
    source: Path | None
    ids: list[int]
    objects: dict[int, ObjectGaussian]
    symmetries: dict[int, dict]
    docs: list[dict]
    include_real: bool = False
    real_scope: str = "free"
    layout: str = "gdrnpp"
    link: bool = False


def _assemble(tmp: Path, out: Path, p: ExportPlan) -> dict:
    """Write the export's files under tmp (renamed to out afterwards) and check them."""
    cam_src = p.source / "camera.json" if p.source else None
    cam = export.camera_json(io.load_json(cam_src) if cam_src and cam_src.is_file() else None,
                             p.ws / p.split)
    io.save_json(tmp / "camera.json", cam)
    names = dataset_obj_names(io.BopDataset(p.source)) if p.source else {}
    io.save_json(tmp / "dataset_info.json", {
        "name": p.name, "source": str(p.source) if p.source else None, "xyz_layout": p.layout,
        "obj_names": {str(v): k for k, v in names.items() if v in p.ids},
        "note": "models are sgpose reconstructions (point clouds), not CAD"})
    n_files = export.copy_tree(p.ws / p.split, tmp / p.split, p.link)
    export.copy_tree(p.ws / "xyz_crop" / p.split, io.xyz_root(tmp, p.split, p.layout), p.link)
    n_coco = export.write_coco(tmp / p.split, p.name, p.ids)
    info = export.write_models(tmp, p.objects, p.symmetries)
    checks = {p.split: export.check_split(tmp, p.split, io.xyz_root(tmp, p.split, p.layout))}
    real = None
    if p.include_real and p.docs:
        from sgpose_cli.generate.real_split import write_real_split
        real = write_real_split(tmp, p.docs, p.objects, p.real_scope,
                                depth_scale=cam.get("depth_scale", 1.0), xyz_layout=p.layout)
        if real["images"]:
            export.write_coco(tmp / "train_real", p.name, p.ids)
            checks["train_real"] = export.check_split(tmp, "train_real",
                                                      io.xyz_root(tmp, "train_real", p.layout))
    _gdrnpp_folder(tmp, out, p, {v: k for k, v in names.items()}, info, cam)
    return {"files": n_files, "coco_annotations": n_coco, "checks": checks, "train_real": real,
            "xyz_layout": p.layout, "depth_scale": cam.get("depth_scale"),
            "diameters_mm": {str(o): round(v["diameter"], 2) for o, v in info.items()}}


def _gdrnpp_folder(tmp: Path, out: Path, p: ExportPlan, obj_names: dict[int, str],
                   info: dict[int, dict], cam: dict) -> None:
    """tmp/gdrnpp/ (`generate.gdrnpp_files`) for the export that tmp becomes at out."""
    from sgpose_cli.generate.gdrnpp_files import write_gdrnpp_folder

    def scenes(d: Path) -> list[int]:
        return sorted(int(s.name) for s in d.glob("[0-9]*") if s.is_dir())
    cams = io.load_scene_camera(next((p.ws / p.split).glob("[0-9]*/scene_camera.json")))
    write_gdrnpp_folder(tmp / "gdrnpp", out, p.name, obj_names, info,
                        next(iter(cams.values()))["cam_K"].tolist(),
                        (int(cam.get("width", 640)), int(cam.get("height", 480))),
                        scenes(tmp / p.split), scenes(tmp / "train_real"))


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
    if syms and len(unknown) == len(syms):       # surely the wrong file: not silently unused
        raise InvalidInputError(symmetries, f"names none of the exported objects {ids}",
                                key=str(unknown[0]))
    if unknown:                                   # e.g. a whole dataset's models_info.json
        ctx.log(f"export-bop: {symmetries}: ignoring objects {unknown}, which the export lacks")
        syms = {o: v for o, v in syms.items() if o in ids}
    docs = [load_views(views_path(ws, o)) for o in ids if views_path(ws, o).is_file()]
    source = Path(docs[0]["dataset"]) if docs else None
    name = name or (source.name if source else "sgpose")
    out = ws / "bop" / name
    objects = {o: load_object(ws, o) for o in ids}
    inputs = sorted(src.glob("[0-9]*/scene_gt.json")) + [o.path for o in objects.values()] + \
        ([symmetries] if symmetries is not None else [])

    plan = ExportPlan(ws, split, name, source, ids, objects, syms, docs, include_real,
                      real_scope, layout, link)

    def run() -> dict:
        with atomic_dir(out) as tmp:
            return _assemble(tmp, out, plan)

    unit = Unit(name, {"split": split, "objects": ids, "symmetries": as_path(symmetries),
                       "include_real": include_real, "layout": layout, "link": link,
                       **({"real_scope": real_scope} if include_real else {})}, inputs,
                [out / "dataset_info.json", out / "models" / "models_info.json",
                 *(out / split / p.parent.name / "scene_gt.json"
                   for p in sorted(src.glob("[0-9]*/scene_gt.json")))], run)
    results = ctx.engine("export-bop").run([unit])
    return StepRun(results, {"dataset": str(out)})
