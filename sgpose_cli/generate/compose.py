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
from typing import Callable

import numpy as np
import torch

from sgpose_cli.bop.gt_info import gt_info_from_counts
from sgpose_cli.generate.layout import SceneSpec
from sgpose_cli.generate.instance_masks import instance_masks
from sgpose_cli.generate.shadows import Shadow, shade
from sgpose_cli.geometry.camera import (backproject_pixels, bbox_from_mask, project_cam,
                                       xyxy_to_xywh)
from sgpose_cli.geometry.roi import window_K
from sgpose_cli.splat.instances import render_instances
from sgpose_cli.splat.object_gaussian import ObjectGaussian, camera_surfels

MASK_ALPHA = 0.5


@dataclass
class InstanceMaps:
    """One annotated instance of a frame: pose (R, t m), masks (H,W bool), XYZ (H,W,3 m,
    zero outside the full mask), its gt_info entry and the full mask's inclusive in-image box
    [x0, y0, x1, y1] ([-1]*4 when empty)."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    mask: np.ndarray
    mask_visib: np.ndarray
    xyz: np.ndarray
    info: dict
    box: list[int]


@dataclass
class Frame:
    """A rendered image: RGB (H,W,3 uint8), depth (H,W m, 0 = none), its instances, timings."""

    rgb: np.ndarray
    depth: np.ndarray
    instances: list[InstanceMaps]
    times: dict[str, float] = field(default_factory=dict)
    n_surfels: int = 0
    n_pairs: int = 0


def _gain(rng: np.random.Generator, jitter: float) -> np.ndarray:
    """A light colour and brightness gain per instance (1 +- jitter, tinted)."""
    return rng.uniform(1 - jitter, 1 + jitter) * (1 + rng.normal(0, jitter / 3, 3))


def _render(parts: list[list[np.ndarray]], inst: np.ndarray, n: int, K: np.ndarray, w: int,
            h: int, renderer: Callable = render_instances) -> dict:
    cat = [torch.as_tensor(np.concatenate([p[k] for p in parts]), dtype=torch.float32)
           for k in range(5)]
    return renderer(*cat, inst, n, torch.as_tensor(K, dtype=torch.float32), w, h)


def _amodal(part: list[np.ndarray], K: np.ndarray, w: int, h: int,
            renderer: Callable = render_instances) -> tuple[int, list[int]]:
    """(px_count_all, bbox_obj) of one instance rendered alone on a window around its
    projection (within the toolkit's 3x canvas)."""
    z = part[0][:, 2]
    front = z > 1e-6
    uv = project_cam(part[0][front], K)
    r = 3 * part[2][front].max(1) * K[0, 0] / z[front]
    x0 = int(np.floor(max((uv[:, 0] - r).min(), -w))) - 2
    y0 = int(np.floor(max((uv[:, 1] - r).min(), -h))) - 2
    x1 = int(np.ceil(min((uv[:, 0] + r).max(), 2 * w))) + 2
    y1 = int(np.ceil(min((uv[:, 1] + r).max(), 2 * h))) + 2
    out = _render([part], np.zeros(len(part[0]), np.int32), 1, window_K(K, x0, y0), x1 - x0,
                  y1 - y0, renderer)
    big = out["inst_alpha"][..., 0] > MASK_ALPHA
    return int(big.sum()), bbox_from_mask(big, offset=(x0, y0))


def backproject(depth: np.ndarray, mask: np.ndarray, K: np.ndarray, R: np.ndarray,
                t: np.ndarray) -> np.ndarray:
    """(H,W,3) model-frame points of the masked pixels' z-depth (m), zero elsewhere."""
    ys, xs = np.nonzero(mask)
    out = np.zeros(mask.shape + (3,), np.float32)
    out[ys, xs] = backproject_pixels(xs, ys, depth[ys, xs], K, R, t)
    return out


def _xyz(own: np.ndarray, scene: np.ndarray, mask: np.ndarray, box: list[int], K: np.ndarray,
         R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """`backproject` of the mask inside its inclusive box [x0, y0, x1, y1], from the
    instance's own depth where it has one and the scene's elsewhere."""
    out = np.zeros(mask.shape + (3,), np.float32)
    if box[0] < 0:
        return out
    x0, y0, x1, y1 = box
    win = (slice(y0, y1 + 1), slice(x0, x1 + 1))
    ys, xs = np.nonzero(mask[win])
    d = own[win][ys, xs]
    d = np.where(d > 0, d, scene[win][ys, xs])
    out[ys + y0, xs + x0] = backproject_pixels(xs + x0, ys + y0, d, K, R, t)
    return out


def _annotate(spec: SceneSpec, parts: list, out: dict, K: np.ndarray,
              renderer: Callable = render_instances) -> tuple[list[InstanceMaps], float]:
    """Masks, gt_info and XYZ of every annotated instance from the joint render, and the
    seconds spent on XYZ."""
    w, h = spec.width, spec.height
    m = instance_masks(out["alpha"], out["share"], out["inst_alpha"], out["depth"], MASK_ALPHA,
                       len(spec.instances))
    instances, t_xyz = [], 0.0
    for i, (o, R, t) in enumerate(spec.instances):
        s, full = m["stats"][i], m["full"][i]
        x0, y0, x1, y1 = s["box_full"]
        if s["n_full"] > 0 and (x0 == 0 or y0 == 0 or x1 == w - 1 or y1 == h - 1):
            px_all, bbox_obj = _amodal(parts[i], K, w, h, renderer)
            px_all = max(px_all, s["n_full"])
        else:
            px_all, bbox_obj = s["n_full"], xyxy_to_xywh(s["box_full"])
        ta = time.perf_counter()
        xyz = _xyz(out["inst_depth"][..., i], out["depth"], full, s["box_full"], K, R, t)
        t_xyz += time.perf_counter() - ta
        info = gt_info_from_counts(px_all, bbox_obj, s["n_visib"], s["n_valid"],
                                   xyxy_to_xywh(s["box_visib"]))
        instances.append(InstanceMaps(o, R, t, full, m["visib"][i], xyz, info, s["box_full"]))
    return instances, t_xyz


def render_frame(spec: SceneSpec, objects: dict[int, ObjectGaussian], rng: np.random.Generator,
                 background: np.ndarray, light_jitter: float = 0.0, noise_sigma: float = 0.0,
                 renderer: Callable = render_instances, shadow: Shadow | None = None) -> Frame:
    """Render one image of the scene over `background` (H,W,3 uint8), darkened by shadow
    where one is given (`generate.shadows`); renderer: the multi-instance pass
    (`splat.instances.render_instances`, or its reference to compare)."""
    t0 = time.perf_counter()
    K = np.asarray(spec.K, float)
    n_ann = len(spec.instances)
    parts = [camera_surfels(objects[o], R, t, _gain(rng, light_jitter) if light_jitter else None)
             for o, R, t in spec.instances]
    parts += [camera_surfels(d, R, t, None) for d, R, t in spec.distractors]
    inst = np.concatenate([np.full(len(p[0]), min(i, n_ann), np.int32)
                           for i, p in enumerate(parts)])
    n_ch = n_ann + (1 if spec.distractors else 0)
    out = _render(parts, inst, n_ch, K, spec.width, spec.height, renderer)
    t1 = time.perf_counter()
    instances, t_xyz = _annotate(spec, parts, out, K, renderer)
    depth = np.where(out["alpha"] > MASK_ALPHA, out["depth"], 0.0).astype(np.float32)
    img = out["rgb"]                      # composited in place over the background
    img *= 255.0
    behind = (1.0 - out["alpha"])[..., None] * background.astype(np.float32)
    if shadow is not None:
        behind *= shade(out["alpha"], shadow)[..., None]
    img += behind
    if noise_sigma > 0:
        img += rng.normal(0, noise_sigma, img.shape)
    np.rint(img, out=img)
    t2 = time.perf_counter()
    return Frame(np.clip(img, 0, 255).astype(np.uint8), depth, instances,
                 {"render_s": t1 - t0, "masks_s": t2 - t1 - t_xyz, "xyz_s": t_xyz}, len(inst),
                 out["n_pairs"])
