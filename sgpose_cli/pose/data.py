"""ROI training samples from an exported BOP dataset (GDRNPP `gdrn_modeling/datasets/*` and
`data_loader.py`): instances with enough visible pixels, dynamic zoom-in crops, colour and
background augmentation, and every target the losses need. Reads only the export (splits,
xyz_crop/, models/ made from the reconstructions)."""

from __future__ import annotations

import functools
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.bop.names import obj_unit
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.generate.export import read_point_cloud
from sgpose_cli.pose import geometry as pg

MIN_VISIB_PX = 32        # GDRNPP drops instances with a smaller visible area
MIN_VISIB_FRACT = 0.1


@dataclass
class Instance:
    """One annotated instance of the export."""

    split: str
    scene: int
    im_id: int
    gt_id: int
    obj_id: int
    R: np.ndarray          # (3,3)
    t: np.ndarray          # (3,) m
    K: np.ndarray          # (3,3)
    bbox_obj: np.ndarray   # x, y, w, h (amodal)
    bbox_visib: np.ndarray  # x, y, w, h of the visible mask (the oracle box at test)


@dataclass
class ObjectModel:
    """What training knows of an object: its reconstruction's points (m), box, symmetries."""

    obj_id: int
    points: np.ndarray      # (P,3) m, a sample of the exported point cloud
    lo: np.ndarray          # (3,) min corner (m)
    size: np.ndarray        # (3,) extent (m)
    diameter: float         # m
    fps: np.ndarray         # (R,3) region centres (m)
    symmetries: np.ndarray  # (S,3,3) rotations (identity first)


def read_models_info(root: Path) -> tuple[Path, dict[int, dict]]:
    """(path, entries by obj_id) of an export's models/models_info.json (exit 3 naming the file
    when absent)."""
    info_path = Path(root) / "models" / "models_info.json"
    if not info_path.is_file():
        raise InvalidInputError(info_path, "missing: the dataset has no models_info.json (an "
                                           "`sgpose export-bop` dataset has one)")
    return info_path, io.load_models_info(info_path)


def load_models(root: Path, obj_ids: list[int], regions: int, n_points: int = 1000,
                seed: int = 0) -> dict[int, ObjectModel]:
    """The exported models (models/ and models_info.json; exit 3 naming the file when absent)."""
    info_path, info = read_models_info(root)
    out = {}
    rng = np.random.default_rng(seed)
    for o in obj_ids:
        if o not in info:
            raise InvalidInputError(info_path, f"object {o} has no entry", key=str(o))
        pts = read_point_cloud(root / "models" / f"{obj_unit(o)}.ply") / 1000.0
        e = info[o]
        lo = np.array([e["min_x"], e["min_y"], e["min_z"]]) / 1000.0
        size = np.array([e["size_x"], e["size_y"], e["size_z"]]) / 1000.0
        sample = pts[rng.choice(len(pts), n_points, replace=len(pts) < n_points)]
        out[o] = ObjectModel(o, sample, lo, np.maximum(size, 1e-6), e["diameter"] / 1000.0,
                             pg.farthest_points(pts, regions), symmetry_rotations(e))
    return out


def symmetry_rotations(entry: dict, step_deg: float = 10.0) -> np.ndarray:
    """(S,3,3) the identity, the discrete symmetries and the continuous ones sampled every
    step_deg (bop_toolkit `misc.get_symmetry_transformations`, rotations only)."""
    from sgpose_cli.geometry.rotations import axis_angle_matrix
    Rs = [np.eye(3)]
    for m in entry.get("symmetries_discrete", []):
        Rs.append(np.asarray(m, float).reshape(4, 4)[:3, :3])
    for c in entry.get("symmetries_continuous", []):
        for a in np.arange(step_deg, 360.0, step_deg):
            Rs.append(axis_angle_matrix(np.radians(a), np.asarray(c["axis"], float)))
    return np.stack(Rs)


def index_instances(root: Path, splits: list[str], obj_ids: list[int] | None = None
                    ) -> list[Instance]:
    """Every usable instance of the splits (visible area >= 32 px, visib_fract >= 0.1)."""
    out = []
    for split in splits:
        sd = root / split
        if not sd.is_dir():
            continue
        for scene in sorted(p for p in sd.iterdir() if p.is_dir() and p.name.isdigit()):
            gt = io.load_scene_gt(scene / "scene_gt.json")
            cams = io.load_scene_camera(scene / "scene_camera.json")
            info = io.load_scene_gt_info(scene / "scene_gt_info.json")
            for im_id, insts in gt.items():
                for k, g in enumerate(insts):
                    e = info[im_id][k]
                    if (obj_ids is not None and g["obj_id"] not in obj_ids) or \
                            e["px_count_visib"] < MIN_VISIB_PX or \
                            e["visib_fract"] < MIN_VISIB_FRACT:
                        continue
                    out.append(Instance(split, int(scene.name), im_id, k, g["obj_id"],
                                        g["cam_R_m2c"], g["cam_t_m2c"].reshape(3) / 1000.0,
                                        cams[im_id]["cam_K"],
                                        np.asarray(e["bbox_obj"], float),
                                        np.asarray(e["bbox_visib"], float)))
    return out


@functools.lru_cache(maxsize=4)
def coord2d(w: int, h: int) -> np.ndarray:
    """(H,W,2) u / W, v / H at integer pixels (GDRNPP `get_2d_coord_np`); cached per image
    size (read-only: ROIs are cropped from it)."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    out = np.stack([xs / w, ys / h], -1)
    out.setflags(write=False)
    return out


def colour_augment(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, saturation, channel gains, blur and noise (float [0,1] RGB)."""
    import cv2
    x = img * rng.uniform(0.6, 1.4) * rng.uniform(0.8, 1.2, 3)
    m = x.mean()
    x = (x - m) * rng.uniform(0.6, 1.4) + m
    g = x.mean(-1, keepdims=True)
    x = (x - g) * rng.uniform(0.5, 1.5) + g
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x.astype(np.float32), (0, 0), rng.uniform(0.3, 1.2))
    x = x + rng.normal(0, rng.uniform(0, 0.04), x.shape)
    return np.clip(x, 0, 1).astype(np.float32)


class RoiDataset:
    """ROI samples of an export's instances; `sample(i, rng)` gives one, augmented when rng is
    given (training) and plain at test."""

    def __init__(self, root: Path, instances: list[Instance], models: dict[int, ObjectModel],
                 classes: list[int], in_res: int, aug: bool = True, bg_prob: float = 0.5,
                 colour_prob: float = 0.8):
        self.root, self.items, self.models = Path(root), instances, models
        self.classes, self.in_res, self.out_res = classes, in_res, in_res // 4
        self.aug, self.bg_prob, self.colour_prob = aug, bg_prob, colour_prob

    def __len__(self) -> int:
        return len(self.items)

    def _files(self, it: Instance):
        sd = self.root / it.split / f"{it.scene:06d}"
        name = f"{it.im_id:06d}_{it.gt_id:06d}"
        rgb = next(p for p in (sd / "rgb" / f"{it.im_id:06d}.jpg",
                               sd / "rgb" / f"{it.im_id:06d}.png") if p.is_file())
        return (sd, name, rgb,
                self.root / "xyz_crop" / it.split / f"{it.scene:06d}" / f"{name}-xyz.pkl")

    def sample(self, i: int, rng: np.random.Generator | None) -> dict[str, np.ndarray]:
        """One sample's inputs and targets (float32 arrays)."""
        it = self.items[i]
        sd, name, rgb_path, xyz_path = self._files(it)
        img = io.read_image(rgb_path).astype(np.float32) / 255.0
        h, w = img.shape[:2]
        vis = io.read_mask(sd / "mask_visib" / f"{name}.png")
        full = io.read_mask(sd / "mask" / f"{name}.png")
        crop = pickle.loads(xyz_path.read_bytes())
        xyz = np.zeros((h, w, 3), np.float32)
        x1, y1, x2, y2 = crop["xyxy"]
        xyz[y1:y2 + 1, x1:x2 + 1] = crop["xyz_crop"].astype(np.float32)
        box = it.bbox_obj.copy()
        box[2:] = np.minimum(box[:2] + box[2:], [w - 1, h - 1]) - np.maximum(box[:2], 0)
        box[:2] = np.maximum(box[:2], 0)                     # amodal, clipped to the image
        c, s = pg.roi_box(box, (w, h), rng if self.aug else None)
        m = self.models[it.obj_id]
        out_r = self.out_res
        xyz_roi = pg.crop(xyz, c, s, out_r, nearest=True)
        obj = np.abs(xyz_roi).sum(-1) > 0
        d = np.linalg.norm(xyz_roi[..., None, :] - m.fps[None, None], axis=-1)
        region = np.where(obj, np.argmin(d, -1) + 1, 0)
        ratio = out_r / s
        roi = pg.crop(img, c, s, self.in_res)
        if rng is not None and self.aug and rng.random() < self.bg_prob:   # at ROI size: cheap
            from sgpose_cli.generate.backgrounds import procedural
            fg = pg.crop(full.astype(np.uint8), c, s, self.in_res, nearest=True) > 0
            bg = procedural(rng, self.in_res, self.in_res).astype(np.float32) / 255.0
            roi = np.where(fg[..., None], roi, bg)
        if rng is not None and self.aug and rng.random() < self.colour_prob:
            roi = colour_augment(roi, rng)
        return {
            "roi": roi.transpose(2, 0, 1),
            "coord2d": pg.crop(coord2d(w, h), c, s, out_r, nearest=True).transpose(2, 0, 1),
            "vis": (pg.crop(vis.astype(np.uint8), c, s, out_r, nearest=True) > 0) & obj,
            "full": pg.crop(full.astype(np.uint8), c, s, out_r, nearest=True) > 0,
            "xyz": np.where(obj[..., None], (xyz_roi - m.lo) / m.size, 0).transpose(2, 0, 1),
            "region": region.astype(np.int64), "cls": np.int64(self.classes.index(it.obj_id)),
            "R": it.R, "t": it.t, "K": it.K, "center": c, "box_wh": box[2:].copy(),
            "ratio": np.float64(ratio), "scale": np.float64(s),
            "site": pg.site_encode(it.t, it.K, c, np.maximum(box[2:], 1.0), ratio),
        }

    def batch(self, idx: list[int], rng: np.random.Generator | None) -> dict:
        """Stacked samples as tensors."""
        import torch
        ss = [self.sample(i, rng) for i in idx]
        out = {}
        for k in ss[0]:
            a = np.stack([s[k] for s in ss])
            out[k] = torch.as_tensor(a if a.dtype.kind in "bi" else a.astype(np.float32))
        return out
