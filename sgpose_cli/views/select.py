"""Choose the reconstruction views of one object (paper, "Implementation details": uniform,
random, maximum rotation difference, maximum IoU; uniform is the paper's default).

Candidates are the annotated instances of the object in one scene whose stored `visib_fract` is
at least `min_visib`, in image-id order. Strategies:
- uniform: indices round(linspace(0, M - 1, n)) over the candidates (evenly over the sequence);
- random: n candidates drawn without replacement with the seed;
- max-rotation: greedy farthest-point sampling of the object-to-camera rotations under the
  geodesic angle, starting from the first candidate (spreads the viewing directions);
- max-iou: the n candidates whose visible mask has the largest IoU with the full mask, i.e. the
  least occluded views (IoU = px_count_visib / px_count_all since the visible mask lies inside the
  full one); ties keep image order.
Every other annotated image of the object is held out, so evaluation never scores a seen view.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sgpose_cli.errors import UsageError
from sgpose_cli.geometry.rotations import farthest_rotations

STRATEGIES = ("uniform", "random", "max-rotation", "max-iou")


@dataclass
class Candidate:
    """One annotated instance of the object: image, GT index, pose (mm), visibility."""

    im_id: int
    gt_id: int
    R: np.ndarray
    t: np.ndarray
    K: np.ndarray
    visib_fract: float
    px_count_all: int
    px_count_visib: int


def candidates(scene_gt: dict, scene_gt_info: dict, scene_camera: dict, obj_id: int
               ) -> list[Candidate]:
    """Every annotated instance of `obj_id`, sorted by (im_id, gt_id)."""
    out = []
    for im_id in sorted(scene_gt):
        for gt_id, g in enumerate(scene_gt[im_id]):
            if g["obj_id"] != obj_id:
                continue
            info = scene_gt_info[im_id][gt_id]
            out.append(Candidate(im_id, gt_id, g["cam_R_m2c"], g["cam_t_m2c"],
                                 scene_camera[im_id]["cam_K"], float(info["visib_fract"]),
                                 int(info.get("px_count_all", 0)),
                                 int(info.get("px_count_visib", 0))))
    return out


def select(cands: list[Candidate], n: int, strategy: str, min_visib: float, seed: int = 0
           ) -> tuple[list[Candidate], list[Candidate]]:
    """(selected, held_out): `n` views among candidates with visib >= min_visib, the rest."""
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")
    pool = [c for c in cands if c.visib_fract >= min_visib]
    if len(pool) < n:
        raise UsageError(f"only {len(pool)} annotated views have visib_fract >= {min_visib}, "
                         f"{n} were asked for (lower --min-visib or --n)")
    if strategy == "uniform":
        idx = np.round(np.linspace(0, len(pool) - 1, n)).astype(int).tolist()
    elif strategy == "random":
        rng = np.random.default_rng(seed)
        idx = sorted(rng.choice(len(pool), size=n, replace=False).tolist())
    elif strategy == "max-rotation":
        idx = sorted(farthest_rotations(np.stack([c.R for c in pool]), n))
    else:  # max-iou
        iou = np.array([c.px_count_visib / c.px_count_all if c.px_count_all > 0
                        else c.visib_fract for c in pool])
        idx = sorted(np.argsort(-iou, kind="stable")[:n].tolist())
    chosen = [pool[i] for i in idx]
    seen_images = {c.im_id for c in chosen}
    held = [c for c in cands if c.im_id not in seen_images]
    return chosen, held


def view_record(c: Candidate, rgb: str, mask: str, mask_visib: str) -> dict[str, Any]:
    """A views-file entry: ids, dataset-relative paths, K, pose (row-major R, t in mm)."""
    return {"im_id": c.im_id, "gt_id": c.gt_id, "rgb": rgb, "mask": mask,
            "mask_visib": mask_visib, "cam_K": np.asarray(c.K).reshape(-1).tolist(),
            "cam_R_m2c": np.asarray(c.R).reshape(-1).tolist(),
            "cam_t_m2c": np.asarray(c.t).reshape(-1).tolist(),
            "visib_fract": c.visib_fract}


def rotation_spread_deg(Rs: list[np.ndarray]) -> float:
    """Smallest pairwise geodesic angle among chosen views (deg): how spread they are."""
    from sgpose_cli.geometry.rotations import geodesic_deg

    if len(Rs) < 2:
        return 0.0
    A = np.stack(Rs)
    d = geodesic_deg(A[:, None], A[None, :])
    d[np.eye(len(Rs), dtype=bool)] = np.inf
    return float(d.min())


@dataclass
class SelectViewsConfig:
    """Defaults of `sgpose select-views` (paper: 10 views, uniform selection)."""

    n: int = 10
    """How many views to select."""
    strategy: str = "uniform"
    """uniform, random, max-rotation or max-iou."""
    min_visib: float = 0.9
    """Candidates need at least this stored visib_fract."""
    seed: int = 0
    """Seed of the random strategy."""

    def problems(self) -> list[tuple[str, str]]:
        """(key, message) for values the selection cannot use."""
        out = []
        if self.n < 1:
            out.append(("n", f"must be at least 1, got {self.n}"))
        if self.strategy not in STRATEGIES:
            out.append(("strategy", f"must be one of {', '.join(STRATEGIES)}, got "
                                    f"{self.strategy!r}"))
        if not 0.0 <= self.min_visib <= 1.0:
            out.append(("min_visib", f"must be a fraction in [0, 1], got {self.min_visib}"))
        return out
