"""ROI training samples from an exported BOP dataset (GDRNPP `gdrn_modeling/datasets/*` and
`data_loader.py`): instances with enough visible pixels, dynamic zoom-in crops, colour and
background augmentation, and every target the losses need. Reads only the export (splits,
xyz_crop/, models/ made from the reconstructions)."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, TypeVar

import numpy as np
import torch

from sgpose_cli.backgrounds import RealBackgrounds, procedural, read_sources
from sgpose_cli.bop import io, xyz_crop
from sgpose_cli.bop.names import obj_unit
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.geometry import roi as groi
from sgpose_cli.geometry.camera import clip_xywh
from sgpose_cli.geometry.sampling import farthest_points
from sgpose_cli.geometry.symmetry import TRAIN_SYM_DISC_STEP, symmetry_rotations
from sgpose_cli.pose import geometry as pg
from sgpose_cli.splat.point_cloud import read_point_cloud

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
    visib_fract: float      # BOP's stored visible fraction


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
                             farthest_points(pts, regions),
                             symmetry_rotations(e, TRAIN_SYM_DISC_STEP))
    return out


def background_sources(root: Path) -> set[tuple[int, int]]:
    """(scene_id, im_id) of the real images whose pixels went into train_pbr's backgrounds
    (`render-occluded --backgrounds views` lists them in each chunk's
    background_sources.json): training images, as train_real's are."""
    return read_sources(Path(root) / "train_pbr")


def real_backgrounds(root: Path) -> RealBackgrounds | None:
    """train_real's images as background sources, each with the visible boxes of every
    instance it annotates (None without train_real)."""
    ds = io.BopDataset(root, must_exist=False)
    images = []
    for sc in ds.scene_ids("train_real") if (Path(root) / "train_real").is_dir() else []:
        info = io.load_scene_gt_info(ds.scene_dir("train_real", sc) / "scene_gt_info.json")
        for im, insts in sorted(info.items()):
            images.append((ds.rgb_path("train_real", sc, im), [e["bbox_visib"] for e in insts],
                           (sc, im)))
    return RealBackgrounds(images) if images else None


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
                                        np.asarray(e["bbox_visib"], float),
                                        float(e["visib_fract"])))
    return out


@functools.lru_cache(maxsize=4)
def coord2d(w: int, h: int) -> np.ndarray:
    """(H,W,2) u / W, v / H at integer pixels (GDRNPP `get_2d_coord_np`); cached per image
    size (read-only: ROIs are cropped from it)."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    out = np.stack([xs / w, ys / h], -1)
    out.setflags(write=False)
    return out


def colour_augment(img: np.ndarray, rng: np.random.Generator,
                   noise_levels: np.ndarray | None = None, jpeg_prob: float = 0.0) -> np.ndarray:
    """Brightness, contrast, saturation, channel gains, blur, noise and JPEG (float [0,1] RGB
    (H,W,3)), in float32 throughout (the draws are float64: each is cast once). The noise sigma
    is uniform in [0, 0.04], or one of noise_levels (`photometric.PhotometricStats.noise_levels`);
    a jpeg_prob share is JPEG-coded at a quality in [60, 95]."""
    import cv2
    f32 = np.float32
    h, w, ch = img.shape
    # on rows of w * 3 values, the per-channel terms repeated along them: numpy's broadcasting
    # over a last axis of 3 runs an inner loop of 3 values, 5-10x slower than a row; the values
    # are the same, operation for operation
    x = np.asarray(img, f32).reshape(h, w * ch) * f32(rng.uniform(0.6, 1.4))
    x *= np.tile(rng.uniform(0.8, 1.2, ch).astype(f32), w)
    m = x.mean(dtype=f32)
    x = (x - m) * f32(rng.uniform(0.6, 1.4)) + m
    g = x[:, 0::ch].copy()
    for c in range(1, ch):                  # the channel mean, summed in numpy's order
        g += x[:, c::ch]
    g = np.repeat(g / f32(ch), ch, axis=1)
    x = (x - g) * f32(rng.uniform(0.5, 1.5)) + g
    x = x.reshape(h, w, ch)
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.2))
    sd = rng.uniform(0, 0.04) if noise_levels is None else \
        noise_levels[rng.integers(len(noise_levels))]
    noise = rng.standard_normal(x.shape)    # the draws of rng.normal(0, sd), a tighter loop
    noise *= sd
    x += noise.astype(f32)
    x = np.clip(x, 0, 1, out=x)
    if jpeg_prob > 0 and rng.random() < jpeg_prob:
        x = jpeg_roundtrip(x, int(rng.integers(60, 96)))
    return x


def jpeg_roundtrip(img: np.ndarray, quality: int) -> np.ndarray:
    """(H,W,3) float [0,1] RGB coded as 8-bit JPEG at quality and decoded (float32)."""
    import cv2
    u8 = np.round(img * 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).astype(np.float32) / np.float32(255)


A = TypeVar("A", np.ndarray, torch.Tensor)


@dataclass
class RoiBatch(Generic[A]):
    """The network's inputs, the targets (`gt_`) and the ROI geometry of a batch of B ROIs,
    torch tensors once stacked (`stack`); one sample (`RoiDataset.sample`) holds the numpy
    arrays without the B axis. S = in_res, M = S / 4 (the output maps); the ROI is the square
    (center, scale) of the image zoomed onto S px (`geometry.roi.crop`). The network's outputs
    are the `out_` keys of `GDRNet.forward`."""

    roi: A          # (B,3,S,S) float32 RGB in [0, 1]
    coord2d: A      # (B,2,M,M) float32 image coordinates u / W, v / H
    cls: A          # (B,) int64 class index (into the model's classes)
    gt_vis: A       # (B,M,M) bool visible mask (and on the model)
    gt_full: A      # (B,M,M) bool full (amodal) mask
    gt_xyz: A       # (B,3,M,M) float32 model coordinates normalised to the box, [0, 1]
    gt_region: A    # (B,M,M) int64 surface region, 1..R (0 off the object)
    gt_R: A         # (B,3,3) float32 rotation model -> camera
    gt_t: A         # (B,3) float32 translation, m
    gt_site: A      # (B,3) float32 SITE (dx, dy in box sizes, dz = t_z / ratio)
    K: A            # (B,3,3) float32 intrinsics of the full image, px
    center: A       # (B,2) float32 ROI centre, px
    box_wh: A       # (B,2) float32 the box's width and height, px
    ratio: A        # (B,) float32 M / scale
    scale: A        # (B,) float32 ROI side in the image, px

    @staticmethod
    def stack(samples: list[RoiBatch[np.ndarray]]) -> RoiBatch[torch.Tensor]:
        """Samples stacked as tensors (bool and int kept, floats as float32)."""
        out = {}
        for f in dataclasses.fields(RoiBatch):
            a = np.stack([getattr(s, f.name) for s in samples])
            out[f.name] = torch.as_tensor(a if a.dtype.kind in "bi" else a.astype(np.float32))
        return RoiBatch(**out)

    def to(self, device: torch.device) -> RoiBatch[torch.Tensor]:
        """The batch's tensors on device."""
        return RoiBatch(**{f.name: getattr(self, f.name).to(device, non_blocking=True)
                           for f in dataclasses.fields(RoiBatch)})

    def pin_memory(self) -> RoiBatch[torch.Tensor]:
        """The batch in pinned host memory (the DataLoader's pin_memory for CUDA copies)."""
        return RoiBatch(**{f.name: getattr(self, f.name).pin_memory()
                           for f in dataclasses.fields(RoiBatch)})

    def select(self, idx) -> RoiBatch:
        """The ROIs idx (an index array or tensor) of a stacked batch."""
        return RoiBatch(**{f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)})

    def __len__(self) -> int:
        return len(self.cls)


@dataclass
class ImageWindow:
    """The decoded part of an instance's files that every ROI drawn for it reads
    (`pose.geometry.roi_bound`): RGB, masks from (x0, y0) of a width x height image, and the
    XYZ crop as stored."""

    x0: int
    y0: int
    width: int
    height: int
    rgb: np.ndarray         # (h,w,3) uint8
    vis: np.ndarray         # (h,w) bool visible mask
    full: np.ndarray        # (h,w) bool full mask
    xyz: dict               # the xyz_crop file ({"xyz_crop", "xyxy"})

    @property
    def nbytes(self) -> int:
        return self.rgb.nbytes + self.vis.nbytes + self.full.nbytes + \
            self.xyz["xyz_crop"].nbytes

    def holds(self, x0: int, y0: int, x1: int, y1: int) -> bool:
        return self.x0 <= x0 and self.y0 <= y0 and x1 <= self.x0 + self.rgb.shape[1] and \
            y1 <= self.y0 + self.rgb.shape[0]


def _union(a: tuple[int, int, int, int], b: tuple[int, int, int, int]
           ) -> tuple[int, int, int, int]:
    """The (x0, y0, x1, y1) window holding both windows a and b."""
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


class RoiDataset:
    """ROI samples of an export's instances; `sample(i, rng)` gives one, augmented when rng is
    given (training) and plain at test."""

    def __init__(self, root: Path, instances: list[Instance], models: dict[int, ObjectModel],
                 classes: list[int], in_res: int, aug: bool = True, bg_prob: float = 0.5,
                 colour_prob: float = 0.8, real_bgs: RealBackgrounds | None = None,
                 bg_real_ratio: float = 0.0, noise_levels: np.ndarray | None = None,
                 jpeg_prob: float = 0.0, cache_mb: float = 0.0, visib_box: float = 0.0):
        self.root, self.items, self.models = Path(root), instances, models
        self.visib_box = visib_box if aug else 0.0
        self.classes, self.in_res, self.out_res = classes, in_res, in_res // 4
        self.aug, self.bg_prob, self.colour_prob = aug, bg_prob, colour_prob
        self.real_bgs = real_bgs if bg_real_ratio > 0 else None
        self.bg_real_ratio = bg_real_ratio
        self.noise_levels, self.jpeg_prob = noise_levels, jpeg_prob
        self.bop = io.BopDataset(self.root, must_exist=False)
        # decoded windows by instance, kept until cache_mb is full (each loading process has
        # its own): PNG and JPEG decoding was half of a batch's loading
        self.cache: dict[int, ImageWindow] = {}
        self.cache_budget, self.cache_bytes = int(cache_mb * 2 ** 20), 0

    def __len__(self) -> int:
        return len(self.items)

    def background(self, rng: np.random.Generator) -> np.ndarray:
        """An (S,S,3) float32 replacement background: procedural, or, for a bg_real_ratio
        share, a crop of a train_real image around its annotated objects."""
        got = None
        if self.real_bgs is not None and rng.random() < self.bg_real_ratio:
            got = self.real_bgs.draw(rng, self.in_res, self.in_res)
        img = got[0] if got is not None else procedural(rng, self.in_res, self.in_res)
        return img.astype(np.float32) / 255.0

    def window(self, i: int, need: tuple[int, int, int, int] | None = None) -> ImageWindow:
        """Instance i's decoded window (`ImageWindow`): from the cache, else read, and kept
        while the budget lasts; `need` (x0, y0, x1, y1) a part that must lie inside it."""
        got = self.cache.get(i)
        if got is not None and (need is None or got.holds(*need)):
            return got
        it, ds = self.items[i], self.bop
        img8 = io.read_image(ds.rgb_path(it.split, it.scene, it.im_id))
        h, w = img8.shape[:2]
        bound = pg.roi_bound(clip_xywh(it.bbox_obj, w, h), (w, h))
        if self.visib_box > 0:         # the visible box's ROIs too: the part it can see
            bound = _union(bound, pg.roi_bound(clip_xywh(it.bbox_visib, w, h), (w, h)))
        if need is not None:           # never reached with roi_box's draws: a safe fallback
            bound = _union(bound, need)
        x0, y0, x1, y1 = bound
        win = (slice(y0, y1), slice(x0, x1))
        out = ImageWindow(x0, y0, w, h, img8[win].copy(),
                          io.read_mask(ds.mask_path(it.split, it.scene, it.im_id, it.gt_id,
                                                    visib=True))[win].copy(),
                          io.read_mask(ds.mask_path(it.split, it.scene, it.im_id,
                                                    it.gt_id))[win].copy(),
                          xyz_crop.load(ds.xyz_crop_path(it.split, it.scene, it.im_id,
                                                         it.gt_id)))
        if need is None and self.cache_bytes + out.nbytes <= self.cache_budget:
            self.cache[i] = out
            self.cache_bytes += out.nbytes
        return out

    def sample(self, i: int, rng: np.random.Generator | None) -> RoiBatch[np.ndarray]:
        """One ROI's inputs and targets (numpy, no batch axis). Only the image window the ROI
        reads (`geometry.roi.roi_window`) is converted and pasted: the same crops as from
        the whole image, at a fraction of the work."""
        it = self.items[i]
        wi = self.window(i)
        w, h = wi.width, wi.height
        box = clip_xywh(it.bbox_obj, w, h)                   # amodal, clipped to the image
        # a share around the visible box, the box of the test-time oracle and of a detector:
        # an occluded object then overflows its ROI as at test (drawn only when on, so the
        # default's random stream is unchanged)
        if rng is not None and self.visib_box > 0 and rng.random() < self.visib_box:
            box = clip_xywh(it.bbox_visib, w, h)
        c, s = pg.roi_box(box, (w, h), rng if self.aug else None)
        x0, y0, x1, y1 = groi.roi_window(c, s, w, h)
        if not wi.holds(x0, y0, x1, y1):
            wi = self.window(i, (x0, y0, x1, y1))
        cw = c - np.array([x0, y0], float)                   # the ROI centre in the window
        win = (slice(y0 - wi.y0, y1 - wi.y0), slice(x0 - wi.x0, x1 - wi.x0))
        img = wi.rgb[win].astype(np.float32) / 255.0
        # the bool masks as the 0 / 1 bytes they are (a view) for cv2's nearest crops
        vis, full = wi.vis[win].view(np.uint8), wi.full[win].view(np.uint8)
        xyz = xyz_crop.full_map(wi.xyz, y1 - y0, x1 - x0, origin=(x0, y0))
        m = self.models[it.obj_id]
        out_r = self.out_res
        xyz_roi = groi.crop(xyz, cw, s, out_r, nearest=True)
        obj = np.abs(xyz_roi).sum(-1) > 0
        region = np.zeros(obj.shape, np.int64)
        region[obj] = np.argmin(np.linalg.norm(xyz_roi[obj][:, None] - m.fps[None], axis=-1),
                                -1) + 1
        ratio = out_r / s
        roi = groi.crop(img, cw, s, self.in_res)
        if rng is not None and self.aug and rng.random() < self.bg_prob:   # at ROI size: cheap
            fg = groi.crop(full, cw, s, self.in_res, nearest=True) > 0
            roi = np.where(fg[..., None], roi, self.background(rng))
        if rng is not None and self.aug and rng.random() < self.colour_prob:
            roi = colour_augment(roi, rng, self.noise_levels, self.jpeg_prob)
        return RoiBatch(
            roi=roi.transpose(2, 0, 1),
            coord2d=groi.crop(coord2d(w, h)[y0:y1, x0:x1], cw, s, out_r,
                              nearest=True).transpose(2, 0, 1),
            cls=np.int64(self.classes.index(it.obj_id)),
            gt_vis=(groi.crop(vis, cw, s, out_r, nearest=True) > 0) & obj,
            gt_full=groi.crop(full, cw, s, out_r, nearest=True) > 0,
            gt_xyz=np.where(obj[..., None], (xyz_roi - m.lo) / m.size, 0).transpose(2, 0, 1),
            gt_region=region, gt_R=it.R, gt_t=it.t,
            gt_site=pg.site_encode(it.t, it.K, c, np.maximum(box[2:], 1.0), ratio),
            K=it.K, center=c, box_wh=box[2:].copy(), ratio=np.float64(ratio),
            scale=np.float64(s))

    def batch(self, idx: list[int], rngs: list[np.random.Generator] | None
              ) -> RoiBatch[torch.Tensor]:
        """The samples idx stacked as tensors, sample j augmented from rngs[j] (none without
        rngs)."""
        return RoiBatch.stack([self.sample(i, rngs[j] if rngs is not None else None)
                               for j, i in enumerate(idx)])
