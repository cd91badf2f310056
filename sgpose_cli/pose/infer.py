"""Poses of a trained network on real images: ROI of a box, one forward pass, then the pose
from Patch-PnP (allocentric rot6d + SITE) or from PnP-RANSAC on the predicted correspondences
inside the predicted visible mask (GDRNPP `gdrn_evaluator.py` `process_pnp_ransac`)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from sgpose_cli.geometry import roi as groi
from sgpose_cli.geometry.rotations import geodesic_deg, rotation_mean
from sgpose_cli.pose import geometry as pg
from sgpose_cli.pose.config import PoseConfig
from sgpose_cli.pose.data import coord2d
from sgpose_cli.pose.net import GDRNet
from sgpose_cli.pose.train import net_shape
from sgpose_cli import devices, torch_files
from sgpose_cli.errors import InvalidInputError

MODEL_FORMAT = "sgpose-pose-model"   # model.pt's "format" key
MODEL_VERSION = 1                    # its "version": what load_model reads


@dataclass
class PoseModel:
    """A trained network and what inference needs of each class: the object's box (m); and
    the real images it trained on, (scene, im_id), which an evaluation must not score."""

    net: GDRNet
    cfg: PoseConfig
    classes: list[int]
    lo: dict[int, np.ndarray]
    size: dict[int, np.ndarray]
    real_images: frozenset[tuple[int, int]] = frozenset()


def model_fields(cfg: PoseConfig, classes: list[int], models: dict,
                 real_images: set[tuple[int, int]] = frozenset()) -> dict:
    """What a model file holds besides the weights: config, classes, boxes (m), real training
    images (scene, im_id)."""
    import dataclasses
    return {"cfg": dataclasses.asdict(cfg), "classes": [int(c) for c in classes],
            "lo": {int(o): np.asarray(m.lo) for o, m in models.items()},
            "size": {int(o): np.asarray(m.size) for o, m in models.items()},
            "real_images": [[int(sc), int(im)] for sc, im in sorted(real_images)]}


def save_model(path: Path, net: GDRNet, cfg: PoseConfig, classes: list[int], models: dict,
               real_images: set[tuple[int, int]] = frozenset()) -> None:
    """Write the final model file: MODEL_FORMAT, MODEL_VERSION, the weights and model_fields,
    as plain data that `torch.load(path)` opens (docs/formats.md)."""
    torch_files.save(path, {"format": MODEL_FORMAT, "version": MODEL_VERSION,
                            "net": net.state_dict(),
                            **model_fields(cfg, classes, models, real_images)})


def load_model(path: Path, device: torch.device | str = "cpu") -> PoseModel:
    """Read a model file written by save_model (on any device) onto device (exit 3 naming the
    file for any other)."""
    st = torch_files.load(path, "pose model file")
    if st.get("format") != MODEL_FORMAT or st.get("version") != MODEL_VERSION:
        raise InvalidInputError(path, f"not a {MODEL_FORMAT} version {MODEL_VERSION} file "
                                      f"(format {st.get('format')!r}, version "
                                      f"{st.get('version')!r}): retrain with this sgpose")
    try:
        cfg = PoseConfig(**{k: tuple(v) if isinstance(v, list) else v
                            for k, v in st["cfg"].items()})
        net = GDRNet(net_shape(cfg, len(st["classes"])))
        net.load_state_dict(st["net"])
        lo = {int(o): v.numpy() for o, v in st["lo"].items()}
        size = {int(o): v.numpy() for o, v in st["size"].items()}
    except (KeyError, TypeError, RuntimeError, AttributeError) as e:
        raise InvalidInputError(path, f"inconsistent model file ({str(e)[:200]})") from None
    net.to(device).eval()
    return PoseModel(net, cfg, [int(c) for c in st["classes"]], lo, size,
                     frozenset((int(sc), int(im)) for sc, im in st.get("real_images", [])))


TTA_INLIER_DEG = 30.0
"""Test-time augmentation: a jittered ROI's rotation enters the mean only within this angle
of the plain ROI's. Off the plain reading by more is another mode (a symmetric object's flip,
which the network's symmetry-aware training leaves free), not noise to average."""


def tta_mean(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(R (3,3), t (3,), n) of the readings R (N,3,3), t (N,3) of N ROIs, the plain ROI's
    first: the chordal mean of the n rotations within TTA_INLIER_DEG of the first, and the
    mean of all N translations (any unit)."""
    keep = geodesic_deg(R, R[:1]) <= TTA_INLIER_DEG    # the plain ROI's always
    return rotation_mean(R[keep]), t.mean(0), int(keep.sum())


@torch.no_grad()
def forward_roi(model: PoseModel, img: np.ndarray, K: np.ndarray, obj_id: int,
                bbox_xywh: np.ndarray, tta: bool = False) -> dict[str, np.ndarray]:
    """The network's reading of one box: vis and full (M,M) visible and full mask
    probabilities, xyz (M,M,3) model points (m), uv (M,M,2) their pixels in the image, the
    Patch-PnP pose R (3,3), t (3,) m, and the ROI (center, scale px); M = in_res / 4.
    With tta, R and t are the mean over the ROIs of `pg.roi_grid` (27, one batch):
    translations averaged, rotations by their chordal mean among those within
    TTA_INLIER_DEG of the plain ROI's; the maps stay the plain ROI's, and n_tta counts the
    ROIs averaged. img (H,W,3) float32 RGB in [0, 1]."""
    h, w = img.shape[:2]
    cfg = model.cfg
    rois = pg.roi_grid(bbox_xywh, (w, h)) if tta else [pg.roi_box(bbox_xywh, (w, h), None)]
    out_r = cfg.in_res // 4
    cc = coord2d(w, h)
    crops = np.stack([groi.crop(img, c, s, cfg.in_res) for c, s in rois])
    c2d = np.stack([groi.crop(cc, c, s, out_r, nearest=True) for c, s in rois])
    # contiguous NCHW for any N: a strided view of the stacks is channels-last, which oneDNN
    # rounds differently (1e-5 in the masks), so a reading would depend on the layout
    x = np.ascontiguousarray(crops.transpose(0, 3, 1, 2))
    x2 = np.ascontiguousarray(c2d.transpose(0, 3, 1, 2))
    n = len(rois)
    dev = next(model.net.parameters()).device
    cls = torch.full((n,), model.classes.index(obj_id), dtype=torch.long, device=dev)
    with devices.autocast(dev):
        out = model.net(torch.as_tensor(x).to(dev), torch.as_tensor(x2).to(dev), cls)
    out = {k: v.float().cpu() for k, v in out.items()}
    box_wh = np.maximum(np.asarray(bbox_xywh[2:], float), 1.0)
    cs = np.stack([c for c, _ in rois])
    ss = np.array([s for _, s in rois])
    t = pg.site_decode(out["out_site"], torch.as_tensor(np.repeat(K[None], n, 0)),
                       torch.as_tensor(cs), torch.as_tensor(np.repeat(box_wh[None], n, 0)),
                       torch.as_tensor(out_r / ss, dtype=torch.float32)  # as the SITE z
                       ).double()
    R = pg.allo_to_ego(pg.rot6d_to_matrix(out["out_rot6d"].double()), t).numpy()
    t = t.numpy()
    R_est, t_est, n_tta = tta_mean(R, t) if tta else (R[0], t[0], 1)
    xyz = torch.sigmoid(out["out_xyz"][0]).numpy().transpose(1, 2, 0) * model.size[obj_id] + \
        model.lo[obj_id]
    return {"vis": torch.sigmoid(out["out_vis"][0]).numpy(),
            "full": torch.sigmoid(out["out_full"][0]).numpy(), "xyz": xyz,
            "uv": c2d[0] * np.array([w, h]), "R": R_est, "t": t_est,
            "center": rois[0][0], "scale": rois[0][1], "n_tta": n_tta}


def image_masks(f: dict, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(visible, full) mask probabilities (H,W float32) of a `forward_roi` reading, warped
    from its ROI back onto the image (zero outside the ROI)."""
    import cv2

    m = f["vis"].shape[0]
    M = groi.crop_matrix(f["center"], f["scale"], m)
    back = lambda a: cv2.warpAffine(a.astype(np.float32), M, (width, height),  # noqa: E731
                                    flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR)
    return back(f["vis"]), back(f["full"])


def ransac_pose(f: dict, K: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(R, t m) of PnP-RANSAC on a reading's correspondences inside its visible mask; None
    below 6 pixels or 4 inliers."""
    sel = f["vis"] > 0.5
    if sel.sum() < 6:
        return None
    R, t, n = pg.pnp_ransac(f["xyz"][sel], f["uv"][sel], K)
    return (R, t) if n >= 4 else None


def estimate(model: PoseModel, img: np.ndarray, K: np.ndarray, obj_id: int,
             bbox_xywh: np.ndarray, solver: str = "patch-pnp", tta: bool = False) -> dict:
    """Pose of one instance: {R, t (mm), score, time_s, and the network's reading `roi`};
    img (H,W,3) RGB, uint8 or float32 in [0, 1] (convert once per image when it has several
    instances); tta: Patch-PnP's pose averaged over jittered ROIs (`forward_roi`; PnP-RANSAC
    reads the plain ROI's correspondences either way)."""
    t0 = time.perf_counter()
    if img.dtype == np.uint8:
        img = img.astype(np.float32) / 255.0
    f = forward_roi(model, img, K, obj_id, bbox_xywh, tta)
    vis, R, t = f["vis"], f["R"], f["t"]
    score = float(vis[vis > 0.5].mean()) if (vis > 0.5).any() else float(vis.max())
    if solver == "ransac":
        R, t = ransac_pose(f, K) or (R, t)
    return {"R": R, "t": np.asarray(t, float) * 1000.0, "score": score,
            "time_s": time.perf_counter() - t0, "roi": f}
