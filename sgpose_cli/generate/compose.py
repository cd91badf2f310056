"""One synthetic image from a SceneSpec: every instance's surfels moved into the camera and
composited in one depth-sorted pass (`splat.instances`), then masks, depth, 2D-3D
correspondences and gt_info per instance.

- Visible mask of instance i: the scene's alpha > MASK_ALPHA and i holds the largest share of
  the pixel's blend weight (so two instances' visible masks never overlap, and their union with
  the distractors' is the scene's alpha > MASK_ALPHA).
- Full (amodal) mask: i's own alpha, rendered as if alone, > MASK_ALPHA, or its visible mask
  (a full mask always holds the visible one).
- Depth: the scene's median depth (d^alpha / alpha, the surface of the paper's alpha-blended
  depth) where alpha > MASK_ALPHA, 0 elsewhere.
- Correspondence (XYZ) of i: each full-mask pixel back-projected with K from i's own median
  depth (the scene's where it has none) and taken into the model frame with i's pose, metres.
- gt_info: bop_toolkit's keys; an instance cut by the image border is rendered alone on a
  window around its projection so bbox_obj and px_count_all count the parts outside the image,
  as the toolkit's 3x canvas does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from sgpose_cli.bop.gt_info import gt_info_entry
from sgpose_cli.generate.layout import SceneSpec
from sgpose_cli.generate.objects import ObjectGaussian
from sgpose_cli.geometry.camera import backproject_pixels, bbox_from_mask
from sgpose_cli.geometry.rotations import matrix_to_quat_wxyz, quat_multiply
from sgpose_cli.splat.instances import render_instances

MASK_ALPHA = 0.5


@dataclass
class InstanceMaps:
    """One annotated instance of a frame: pose (R, t m), masks (H,W bool), XYZ (H,W,3 m,
    zero outside the full mask) and its gt_info entry."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    mask: np.ndarray
    mask_visib: np.ndarray
    xyz: np.ndarray
    info: dict


@dataclass
class Frame:
    """A rendered image: RGB (H,W,3 uint8), depth (H,W m, 0 = none), its instances, timings."""

    rgb: np.ndarray
    depth: np.ndarray
    instances: list[InstanceMaps]
    times: dict[str, float] = field(default_factory=dict)
    n_surfels: int = 0
    n_pairs: int = 0


def camera_surfels(obj: ObjectGaussian, R: np.ndarray, t: np.ndarray,
                    gain: np.ndarray | None) -> list[np.ndarray]:
    """means, quats, scales, opacities, colours of an object at pose (R, t) in the camera."""
    q = quat_multiply(matrix_to_quat_wxyz(R), obj.quats)
    return [obj.means @ R.T + t, q, obj.scales, obj.opacities, obj.colours(R, t, gain)]


def _gain(rng: np.random.Generator, jitter: float) -> np.ndarray:
    """A light colour and brightness gain per instance (1 +- jitter, tinted)."""
    return rng.uniform(1 - jitter, 1 + jitter) * (1 + rng.normal(0, jitter / 3, 3))


def _render(parts: list[list[np.ndarray]], inst: np.ndarray, n: int, K: np.ndarray, w: int,
            h: int) -> dict:
    cat = [torch.as_tensor(np.concatenate([p[k] for p in parts]), dtype=torch.float32)
           for k in range(5)]
    return render_instances(*cat, inst, n, torch.as_tensor(K, dtype=torch.float32), w, h)


def _amodal(part: list[np.ndarray], K: np.ndarray, w: int, h: int) -> tuple[int, list[int]]:
    """(px_count_all, bbox_obj) of one instance rendered alone on a window around its
    projection (within the toolkit's 3x canvas)."""
    z = part[0][:, 2]
    front = z > 1e-6
    uv = (part[0][front] @ K.T)[:, :2] / z[front, None]
    r = 3 * part[2][front].max(1) * K[0, 0] / z[front]
    x0 = int(np.floor(max((uv[:, 0] - r).min(), -w))) - 2
    y0 = int(np.floor(max((uv[:, 1] - r).min(), -h))) - 2
    x1 = int(np.ceil(min((uv[:, 0] + r).max(), 2 * w))) + 2
    y1 = int(np.ceil(min((uv[:, 1] + r).max(), 2 * h))) + 2
    Kw = K.copy()
    Kw[0, 2] -= x0
    Kw[1, 2] -= y0
    out = _render([part], np.zeros(len(part[0]), np.int32), 1, Kw, x1 - x0, y1 - y0)
    big = out["inst_alpha"][..., 0] > MASK_ALPHA
    return int(big.sum()), bbox_from_mask(big, offset=(x0, y0))


def backproject(depth: np.ndarray, mask: np.ndarray, K: np.ndarray, R: np.ndarray,
                t: np.ndarray) -> np.ndarray:
    """(H,W,3) model-frame points of the masked pixels' z-depth (m), zero elsewhere."""
    ys, xs = np.nonzero(mask)
    out = np.zeros(mask.shape + (3,), np.float32)
    out[ys, xs] = backproject_pixels(xs, ys, depth[ys, xs], K, R, t)
    return out


def render_frame(spec: SceneSpec, objects: dict[int, ObjectGaussian], rng: np.random.Generator,
                 background: np.ndarray, light_jitter: float = 0.0, noise_sigma: float = 0.0
                 ) -> Frame:
    """Render one image of the scene over `background` (H,W,3 uint8)."""
    t0 = time.perf_counter()
    w, h, K = spec.width, spec.height, np.asarray(spec.K, float)
    n_ann = len(spec.instances)
    parts = [camera_surfels(objects[o], R, t, _gain(rng, light_jitter) if light_jitter else None)
             for o, R, t in spec.instances]
    parts += [camera_surfels(d, R, t, None) for d, R, t in spec.distractors]
    inst = np.concatenate([np.full(len(p[0]), min(i, n_ann), np.int32)
                           for i, p in enumerate(parts)])
    n_ch = n_ann + (1 if spec.distractors else 0)
    out = _render(parts, inst, n_ch, K, w, h)
    t1 = time.perf_counter()
    fg = out["alpha"] > MASK_ALPHA
    owner = np.argmax(out["share"], -1)
    depth = np.where(fg, out["depth"], 0.0).astype(np.float32)
    instances = []
    t_xyz = 0.0
    for i, (o, R, t) in enumerate(spec.instances):
        visib = fg & (owner == i)
        full = (out["inst_alpha"][..., i] > MASK_ALPHA) | visib
        if full[0].any() or full[-1].any() or full[:, 0].any() or full[:, -1].any():
            px_all, bbox_obj = _amodal(parts[i], K, w, h)
            px_all = max(px_all, int(full.sum()))
        else:
            px_all, bbox_obj = int(full.sum()), bbox_from_mask(full)
        ta = time.perf_counter()
        own = out["inst_depth"][..., i]
        xyz = backproject(np.where(own > 0, own, out["depth"]), full, K, R, t)
        t_xyz += time.perf_counter() - ta
        instances.append(InstanceMaps(o, R, t, full, visib, xyz,
                                      gt_info_entry(px_all, bbox_obj, full, visib,
                                                    valid=depth > 0)))
    a = out["alpha"][..., None]
    img = out["rgb"] * 255.0 + (1.0 - a) * background.astype(np.float32)
    if noise_sigma > 0:
        img += rng.normal(0, noise_sigma, img.shape)
    t2 = time.perf_counter()
    return Frame(np.clip(np.round(img), 0, 255).astype(np.uint8), depth, instances,
                 {"render_s": t1 - t0, "masks_s": t2 - t1 - t_xyz, "xyz_s": t_xyz},
                 len(inst), out["n_pairs"])
