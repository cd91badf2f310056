"""`sgpose masks` as a library call: masks, visible masks and gt_info for one BOP scene.

GT meshes are read here because this is ground truth for datasets that lack masks; the
CAD-free pipeline itself (reconstruct, generate, pose) never imports this module.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import Scene, image_size
from sgpose_cli.meshrender.gt_info import instance_gt

BBOX_TOL_PX = 2  # agreement tolerance reported for stored vs rendered bbox_obj


def scene_masks(ds: io.BopDataset, out: io.BopDataset, split: str, scene: Scene,
                models: dict[int, io.Model], force: bool = False, backend: str = "zbuffer",
                progress: Callable[[int], None] | None = None) -> dict:
    """Write `mask/` and `mask_visib/` of every instance into `out`; fill or check gt_info.

    Mask files already present are kept unless `force` (each is written atomically, so an
    interrupted run resumes where it stopped). A stored scene_gt_info.json is never
    overwritten: it is checked against the rendering (bbox_obj within BBOX_TOL_PX).
    """
    width, height = image_size(ds, split, scene)
    computed: dict[int, list[dict]] = {}
    written = kept = 0
    for im_id in sorted(scene.gt):
        insts = scene.gt[im_id]
        paths = [(out.mask_path(split, scene.scene_id, im_id, g),
                  out.mask_path(split, scene.scene_id, im_id, g, visib=True))
                 for g in range(len(insts))]
        need_masks = force or not all(p.is_file() and q.is_file() for p, q in paths)
        # Always rendered: the result either fills gt_info or checks the stored one.
        res = instance_gt([models[g["obj_id"]] for g in insts],
                          [(g["cam_R_m2c"], g["cam_t_m2c"]) for g in insts],
                          scene.camera[im_id]["cam_K"], width, height, backend=backend)
        computed[im_id] = [r["info"] for r in res]
        if need_masks:
            for (p, q), r in zip(paths, res):
                io.write_mask(p, r["mask"])
                io.write_mask(q, r["mask_visib"])
                written += 2
        else:
            kept += 2 * len(insts)
        if progress:
            progress(1)
    report: dict = {"images": len(scene.gt), "masks_written": written, "masks_kept": kept}
    info_out = out.scene_file(split, scene.scene_id, "scene_gt_info.json")
    if scene.gt_info is None:
        io.save_scene_gt_info(info_out, computed)
        report["gt_info"] = "written"
    else:
        report["gt_info"] = "checked"
        report.update(compare_gt_info(scene.gt_info, computed))
    return report


def compare_gt_info(stored: dict, rendered: dict, tol: int = BBOX_TOL_PX) -> dict:
    """Share of instances whose stored bbox_obj agrees with the rendered one within `tol` px."""
    errs, dv = [], []
    for im_id, infos in rendered.items():
        for s, r in zip(stored[im_id], infos):
            if s["bbox_obj"][0] == -1 or r["bbox_obj"][0] == -1:
                continue
            errs.append(np.abs(np.asarray(s["bbox_obj"]) - np.asarray(r["bbox_obj"])).max())
            dv.append(abs(float(s["visib_fract"]) - float(r["visib_fract"])))
    errs_a = np.asarray(errs, dtype=float)
    return {"bbox_obj_compared": int(errs_a.size),
            "bbox_obj_within_tol": float(np.mean(errs_a <= tol)) if errs_a.size else 1.0,
            "bbox_obj_max_err_px": float(errs_a.max()) if errs_a.size else 0.0,
            "bbox_tol_px": tol,
            "visib_fract_mean_abs_diff": float(np.mean(dv)) if dv else 0.0}


@dataclass
class MasksConfig:
    """Defaults of `sgpose masks`."""

    backend: str = "zbuffer"
    """zbuffer (the compiled rasterizer) or raycast (embree)."""

    def problems(self) -> list[tuple[str, str]]:
        """(key, message) for values the step cannot use."""
        if self.backend not in ("zbuffer", "raycast"):
            return [("backend", f"must be zbuffer or raycast, got {self.backend!r}")]
        return []
