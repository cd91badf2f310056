"""RGB render-and-compare pose refinement on the object Gaussian.

Each level of a coarse-to-fine schedule (`levels`: ROI resolutions, e.g. a quarter of the
image's, a half, then the image's own) cuts a square ROI around the pose's projection and the
mask (`geometry.roi`: the render's camera is `roi_K`, so render and crop align to the pixel)
and runs Levenberg-Marquardt on six pose parameters, all in ROI pixels of image motion so that
one damping and one prior suit them all:

- p[0:3] rotation about the camera axes through the model origin, the angle times the object's
  projected radius r (px): a turn that moves the silhouette's rim by p px;
- p[3:5] the projected model origin shifted by p px;
- p[5] the depth scaled by exp(-p / r): the silhouette grows by p px at its rim.

The residuals per ROI pixel (RGB in [0, 1]; the pose-free SITE-like scaling keeps depth as well
conditioned as the in-plane terms):

- silhouette: rendered alpha - the full-mask probability (GS-Pose's silhouette term: what fixes
  depth); with a visible mask only, alpha - visible, down-weighted where the render may be
  hidden (`occluded_weight`);
- our network's masks fused with the colour posterior first (`Observation.colour_fuse`,
  `region.fuse`);
- without any mask, the rendered alpha - the colour posterior P(object | colour) of the crop
  (`region.py`: PWP3D's region term, histograms of the render's colours and of a ring of the
  image around the ROI), the depth held and the rotation's prior narrow (`colour_*`);
- photometric: the premultiplied render - the image inside the visible mask; without any mask,
  the render composited over the image - the image, so the background cancels;
- depth, where the observation has it (RGB-D): the rendered median depth - the observed one
  inside the visible mask (without masks, wherever both exist), weighted by the rendered
  alpha and expressed in ROI px of the silhouette motion that the same depth error gives
  (r / z per metre), so that a measured depth outweighs a silhouette biased by a pixel;
- Cauchy weights on the photometric and depth residuals (IRLS), and a prior toward the
  initial pose (`prior_px` wide, growing with the ROI side; without masks `colour_prior_px`
  and `colour_turn_prior_px`, or `nomask_prior_px` without the colour term, the depth held,
  as with `Observation.hold_depth`, unless there is depth; with our network's
  masks the rotation's `net_mask_turn_px`, `Observation.turn_prior_px`);
- the render-domain bias (`_Level.rebias`) subtracted from every render, carried along by
  the image motion of the in-plane parameters (`_Level.bias_at`), and re-estimated whenever
  the out-of-plane turns have moved `rebias_px` (the others `rewarp_px`).

The Jacobian is by forward differences (5-6 renders, `step_px` apart, two at a time on
`threads` 2: `render.render_rois`), then kept up to date by Broyden's rank-one rule from each
trial step (one render); a step is accepted only when it lowers the cost, so the refinement
never moves a pose that no step improves. Several hypotheses run the first level each, side by
side (`render.side_by_side`); the lowest cost goes on. The last
level starts from the coarse levels' pose only if its own cost there is lower than at the
initial pose (`last_level_guard`): a coarse level can move an exact pose by more than the last
level takes back.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from sgpose_cli.geometry import roi as groi
from sgpose_cli.geometry.camera import EMPTY_BOX, mask_box_xyxy, project_centre, project_pts
from sgpose_cli.pose.geometry import roi_box
from sgpose_cli.refine import region
from sgpose_cli.refine.config import RefineConfig
from sgpose_cli.refine.render import (REFERENCE_MAX_SIDE, SurfelTensors, coverage_factor,
                                      render_coverage, render_roi, render_rois,
                                      side_by_side)
from sgpose_cli.splat.constants import FILTER_SIZE


@dataclass
class Observation:
    """What renders are compared with, in the full image."""

    image: np.ndarray                 # (H,W,3) float32 RGB in [0, 1]
    K: np.ndarray                     # (3,3) px
    visib: np.ndarray | None = None   # (H,W) float32 visible-mask probability
    full: np.ndarray | None = None    # (H,W) float32 full (amodal) mask probability
    depth: np.ndarray | None = None   # (H,W) float32 z-depth (m), 0 where none
    hold_depth: bool = False          # keep the start's depth even with masks
    turn_prior_px: float = 0.0        # > 0: the rotation's prior width instead of prior_px
    colour_fuse: bool = False         # fuse the masks with the colour posterior (unsure masks)

    @property
    def masked(self) -> bool:
        """Whether a visible or full mask is given."""
        return self.visib is not None or self.full is not None


def mask_trust(cfg: RefineConfig, source: str) -> dict:
    """The Observation fields for masks from `source` ("network", "oracle", "file", "none"):
    for our network's masks, its depth held unless `net_mask_depth`, its rotation kept
    within `net_mask_turn_px` and the masks fused with the colour posterior if
    `net_mask_colour`; for a segmentation file's, the depth held unless `file_mask_depth`
    (config docstrings); none for the others."""
    if source == "file":
        return {"hold_depth": not cfg.file_mask_depth}
    if source != "network":
        return {}
    return {"hold_depth": not cfg.net_mask_depth, "turn_prior_px": cfg.net_mask_turn_px,
            "colour_fuse": cfg.net_mask_colour and cfg.colour_bins > 0}


def refine_with_network_masks(cfg: RefineConfig, visib: np.ndarray, full: np.ndarray) -> bool:
    """Whether an estimate with our network's visible and full mask probabilities (H,W) is
    refined: its visible mask holds at least `net_mask_min_visible` of its full mask."""
    return float(visib.sum()) >= cfg.net_mask_min_visible * float(full.sum())


def network_observation(cfg: RefineConfig, image: np.ndarray, K: np.ndarray, visib: np.ndarray,
                        full: np.ndarray, depth: np.ndarray | None = None
                        ) -> Observation | None:
    """What an estimate with our network's visible and full mask probabilities (H,W) is
    refined against: its masks (`mask_trust`), or where they call it occluded
    (`refine_with_network_masks`) none: no masks if `occluded_without_masks`, else None (the
    estimate is left as it is)."""
    if refine_with_network_masks(cfg, visib, full):
        return Observation(image, K, visib, full, depth, **mask_trust(cfg, "network"))
    if not cfg.occluded_without_masks:
        return None
    return Observation(image, K, None, None, depth, **mask_trust(cfg, "none"))


@dataclass
class RoiFrame:
    """One level's ROI: centre (2,) and side `scale` (px) in the image, `size` px rendered,
    its camera K, ROI px per image px, and the object's projected radius r (ROI px)."""

    center: np.ndarray
    scale: float
    size: int
    K: np.ndarray
    ratio: float
    radius: float


@dataclass
class Refined:
    """A refined pose (R, t in m), its final data cost, and what it took."""

    R: np.ndarray
    t: np.ndarray
    cost: float
    renders: int = 0
    seconds: float = 0.0
    history: list[float] = field(default_factory=list)


def projected_box(s: SurfelTensors, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> list:
    """[x, y, w, h] of an object's projected opaque centres at pose (R, t m)."""
    uv = project_pts(s.points, K, R, t)
    (x0, y0), (x1, y1) = uv.min(0), uv.max(0)
    return [float(x0), float(y0), float(x1 - x0), float(y1 - y0)]


def roi_frame(s: SurfelTensors, obs: Observation, R: np.ndarray, t: np.ndarray, level: float,
              cfg: RefineConfig) -> RoiFrame:
    """The ROI of a pose at resolution `level` (ROI px per image px, the side kept within
    [min_side, max_side]): the box of the projected model points and of the mask, padded."""
    h, w = obs.image.shape[:2]
    x0, y0, bw, bh = projected_box(s, obs.K, R, t)
    x1, y1 = x0 + bw, y0 + bh
    for m in (obs.full, obs.visib):
        mb = mask_box_xyxy(m > 0.5) if m is not None else EMPTY_BOX
        if mb[0] >= 0:
            x0, y0, x1, y1 = min(x0, mb[0]), min(y0, mb[1]), max(x1, mb[2]), max(y1, mb[3])
            break
    c, scale = roi_box(np.array([x0, y0, x1 - x0, y1 - y0]), (w, h), None, pad=cfg.pad)
    scale = max(scale, 8.0)
    size = int(np.clip(round(scale * level / 8) * 8, cfg.min_side, cfg.max_side))
    ratio = size / scale
    radius = obs.K[0, 0] * s.radius / t[2] * ratio
    return RoiFrame(c, scale, size, groi.roi_K(obs.K, c, scale, size), ratio, max(radius, 1.0))


def apply(R: np.ndarray, t: np.ndarray, p: np.ndarray, K: np.ndarray, fr: RoiFrame
          ) -> tuple[np.ndarray, np.ndarray]:
    """The pose moved by parameters p (6,) in the frame's units (module docstring)."""
    dR, _ = cv2.Rodrigues(np.asarray(p[:3], np.float64) / fr.radius)
    uv = project_centre(K, t) + np.asarray(p[3:5]) / fr.ratio
    z = t[2] * np.exp(-p[5] / fr.radius)
    return dR @ R, z * np.linalg.solve(K, np.array([uv[0], uv[1], 1.0]))


def params_of(R: np.ndarray, t: np.ndarray, R0: np.ndarray, t0: np.ndarray, K: np.ndarray,
              fr: RoiFrame) -> np.ndarray:
    """The parameters p with apply(R0, t0, p) = (R, t) (the inverse of `apply`)."""
    w, _ = cv2.Rodrigues(R @ R0.T)
    duv = (project_centre(K, t) - project_centre(K, t0)) * fr.ratio
    return np.concatenate([w.ravel() * fr.radius, duv, [-np.log(t[2] / t0[2]) * fr.radius]])


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(a, (0, 0), sigma) if sigma > 0 else a


def crops(obs: Observation, fr: RoiFrame) -> dict[str, np.ndarray | None]:
    """The image and masks cut to the frame, low-passed first as the rasterizer low-passes
    its surfels (a Gaussian of sqrt(2)/2 ROI px, 2DGS's filter), so that a zoomed-out ROI
    neither aliases the texture nor sharpens the mask against the render (a level blurs them
    further, as its renders)."""
    # the extra blur from the image's resolution to the ROI's (image px)
    sigma = FILTER_SIZE * np.sqrt(max(0.0, 1.0 / fr.ratio ** 2 - 1.0))
    x0, y0 = (np.floor(fr.center - fr.scale / 2 - 4 * sigma - 2)).astype(int)
    x1, y1 = (np.ceil(fr.center + fr.scale / 2 + 4 * sigma + 2)).astype(int)

    def cut(a):
        if a is None:
            return None
        h, w = a.shape[:2]
        win = (slice(max(y0, 0), min(y1, h)), slice(max(x0, 0), min(x1, w)))
        b = np.ascontiguousarray(a, np.float32).copy()
        if b[win].size and sigma > 0.3:
            b[win] = cv2.GaussianBlur(b[win], (0, 0), sigma)
        return groi.crop(b, fr.center, fr.scale, fr.size)
    return {"image": cut(obs.image), "visib": cut(obs.visib), "full": cut(obs.full)}


def depth_residuals(ren: dict, observed: np.ndarray, px_per_m: float, cfg: RefineConfig
                    ) -> np.ndarray:
    """Rendered minus observed depth (ROI px of silhouette motion) where both exist, weighted
    by the rendered alpha so that a pixel enters as the silhouette reaches it (N,)."""
    d = ren["depth"]
    r = np.where((d > 0) & (observed > 0), ren["alpha"] * (d - observed), 0.0)
    return cfg.depth_weight * px_per_m * r.ravel()


def residuals(ren: dict, cr: dict, cfg: RefineConfig) -> tuple[np.ndarray, np.ndarray]:
    """(silhouette, photometric) residuals of a render against the crops, weighted but for
    the robust weights (module docstring)."""
    a, img = ren["alpha"], cr["image"]
    w_sil = cfg.silhouette_weight
    if cr["full"] is not None:
        sil = a - cr["full"]
    elif cr["visib"] is not None:
        sil = a - cr["visib"]
        sil = np.where(sil > 0, cfg.occluded_weight * sil, sil)
    elif cr.get("posterior") is not None:
        sil, w_sil = a - cr["posterior"], cfg.colour_weight
        sil = np.where(sil > 0, cfg.colour_occluded_weight * sil, sil)
    else:
        sil = np.zeros(0)
    if cr["visib"] is not None:
        pho = cr["visib"][..., None] * (ren["rgb"] - img)
    elif cr["full"] is not None:
        pho = cr["full"][..., None] * (ren["rgb"] - img)
    else:
        pho = ren["rgb"] - a[..., None] * img        # composited over the image, minus it
    return w_sil * sil.ravel(), cfg.photometric_weight * pho.ravel()


class _Level:
    """The cost of one level as a function of p (renders counted)."""

    def __init__(self, s: SurfelTensors, obs: Observation, R: np.ndarray, t: np.ndarray,
                 R0: np.ndarray, t0: np.ndarray, level: int, cfg: RefineConfig):
        self.s, self.obs, self.R, self.t, self.cfg = s, obs, R, t, cfg
        self.fr = roi_frame(s, obs, R, t, cfg.levels[level], cfg)
        self.blur = float(cfg.blur[level])
        sharp = crops(obs, self.fr)         # blurred below, after the colour posterior read it
        self.p0 = params_of(R, t, R0, t0, obs.K, self.fr)    # this level's start from the init
        self.masked = obs.masked
        # without masks, the colour posterior stands in for the full mask (`region.py`)
        self.region = not self.masked and cfg.colour_bins > 0
        self.depth = self._observed_depth()
        # without masks, or with masks whose scale is not trusted, the depth is held unless
        # the observation measures it (or the colour posterior is trusted with it)
        fits_depth = self.masked or (self.region and cfg.colour_depth)
        self.hold_depth = (obs.hold_depth or not fits_depth) and self.depth is None
        self.px_per_m = self.fr.radius / self.t[2]          # silhouette px per metre of depth
        # the prior's width per parameter (ROI px of this level)
        width = cfg.prior_px if self.masked else \
            cfg.colour_prior_px if self.region else cfg.nomask_prior_px
        self.sigma = np.full(6, width * self.fr.ratio)
        if self.region:
            self.sigma[:3] = cfg.colour_turn_prior_px * self.fr.ratio
        if self.masked and obs.turn_prior_px > 0:
            self.sigma[:3] = obs.turn_prior_px * self.fr.ratio
        self.n = float(self.fr.size ** 2)
        self.renders = 0
        self.w_pho = self.w_dep = None
        self.last: tuple[np.ndarray, dict] | None = None    # the latest render and its p
        self.rebias(np.zeros(6))                            # the posterior reads its render
        if self.region:
            sharp["posterior"] = self._posterior(sharp["image"])
        elif self.masked and obs.colour_fuse:
            # unsure masks (our network's) sharpened by the image's colours
            post = self._posterior(sharp["image"])
            sharp.update({k: region.fuse(sharp[k], post) for k in ("visib", "full")
                          if sharp[k] is not None})
        self.cr = {k: None if v is None else _blur(v, self.blur) for k, v in sharp.items()}

    def _posterior(self, image: np.ndarray) -> np.ndarray:
        """P(object | colour) (S,S) of the level's crop `image` (before the level's blur): the
        foreground colours those of the supersampled render at the level's start, the
        background ones those of the ring around the ROI (`region.py`)."""
        cfg, fr = self.cfg, self.fr
        fg = region.render_colours(self.start["rgb"], self.start["alpha"])
        bg = region.background_ring(self.obs.image, fr.center, fr.scale, cfg.colour_ring,
                                    int(round(cfg.colour_ring * fr.size)))
        return region.posterior(image, region.histogram(*fg, cfg.colour_bins),
                                region.histogram(*bg, cfg.colour_bins), cfg.colour_bins)

    def _observed_depth(self) -> np.ndarray | None:
        """The observed depth (m) cut to the frame without resampling between pixels, inside
        the visible (else full) mask; None without depth or with `depth_weight` 0."""
        obs = self.obs
        if obs.depth is None or self.cfg.depth_weight <= 0:
            return None
        m = obs.visib if obs.visib is not None else obs.full
        d = obs.depth if m is None else np.where(m > 0.5, obs.depth, 0.0)
        return groi.crop(d.astype(np.float32), self.fr.center, self.fr.scale, self.fr.size,
                         nearest=True).astype(np.float64)

    def rebias(self, p: np.ndarray) -> None:
        """Re-estimate the render-domain bias at the pose p: what a render at this level's
        resolution shows beyond what the image would show of the object (the sub-pixel
        low-pass dilation, soft alpha against a binary mask) is its render there minus the
        mask and image that a supersampled render (`render_coverage`, at the image's
        resolution, or at the level's where that is coarser) gives after the observation's
        own resampling. It is subtracted from every render, warped with the in-plane motion
        (`bias_at`), until the pose has turned out of the image plane by `rebias_px` from p
        (or moved `rewarp_px` in the plane): the bias is a rim along the silhouette, so a
        stale one drags the pose back to where it was estimated."""
        fr, s, cfg = self.fr, self.s, self.cfg
        if fr.ratio < 1.0:
            # coarser than the image: coverage on the level's own grid, `supersample` render
            # px per ROI px (area-averaged exactly, where a bilinear resize of an image-grid
            # reference aliased), low-passed as `crops` low-passes the observation (its sigma
            # in ROI px); on LM-O from 10 deg / 30 mm 0.53 > 0.77 recovered at 0.6x the time
            side, sigma = fr.size, FILTER_SIZE * np.sqrt(max(0.0, 1.0 - fr.ratio ** 2))
        else:
            side = int(np.clip(round(fr.scale), fr.size, max(fr.size, REFERENCE_MAX_SIDE)))
            sigma = FILTER_SIZE * np.sqrt(max(0.0, side ** 2 / fr.size ** 2 - 1.0))
        K_hi = groi.roi_K(self.obs.K, fr.center, fr.scale, side)
        f = coverage_factor(side, cfg.supersample, cfg.reference_side)
        hi = render_coverage(s, *self.pose(p), K_hi, side, f, s.threshold)
        lo = self._render(p)
        self.renders += 1
        down = lambda a: cv2.resize(_blur(a.astype(np.float32), sigma), (fr.size, fr.size),  # noqa
                                    interpolation=cv2.INTER_LINEAR).astype(np.float64)
        self.start = {"alpha": down(hi["alpha"]), "rgb": down(hi["rgb"])}
        self.bias = {k: lo[k] - v for k, v in self.start.items()}
        self.start_depth = {"alpha": lo["alpha"], "depth": lo["depth"]}
        self.p_ref = np.array(p, np.float64)

    def bias_at(self, p: np.ndarray) -> dict[str, np.ndarray]:
        """The bias maps carried from p_ref to the pose p by the image motion of its in-plane
        parameters: the projected origin's shift, the turn about the optical axis and the
        scale of the depth change, as one similarity warp about the projected origin. Turns
        out of the image plane change the rim's shape; `rebias` follows those."""
        K = self.fr.K
        (R0, t0), (R1, t1) = self.pose(self.p_ref), self.pose(p)
        w, _ = cv2.Rodrigues(R1 @ R0.T)
        a = t0[2] / t1[2] * np.array([[np.cos(w[2, 0]), -np.sin(w[2, 0])],
                                      [np.sin(w[2, 0]), np.cos(w[2, 0])]])
        M = np.hstack([a, (project_centre(K, t1) - a @ project_centre(K, t0))[:, None]])
        n = self.fr.size
        return {k: cv2.warpAffine(b, M, (n, n), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                for k, b in self.bias.items()}

    def _render(self, p: np.ndarray) -> dict[str, np.ndarray]:
        """The level's render at p (the latest one reused)."""
        if self.last is not None and np.array_equal(self.last[0], p):
            return self.last[1]
        self.renders += 1
        out = render_roi(self.s, *self.pose(p), self.fr.K, self.fr.size)
        self.last = (np.array(p, np.float64), out)
        return out

    def pose(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return apply(self.R, self.t, p, self.obs.K, self.fr)

    def render_many(self, ps: list[np.ndarray]) -> list[dict[str, np.ndarray]]:
        """The level's renders at each p, side by side (`render_rois`)."""
        self.renders += len(ps)
        return render_rois(self.s, [self.pose(p) for p in ps], self.fr.K, self.fr.size,
                           self.cfg.threads)

    def raw(self, p: np.ndarray, out: dict | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(silhouette, photometric, depth) residuals of the pose p, its render (given as out,
        or made) less the bias (the depth from the render itself; empty without observed
        depth)."""
        if out is None and np.array_equal(p, self.p_ref):
            ren, out = self.start, self.start_depth
        else:
            out = self._render(p) if out is None else out
            ren = {k: out[k] - b for k, b in self.bias_at(p).items()}
        if self.blur > 0:
            ren = {k: _blur(v, self.blur) for k, v in ren.items()}
        dep = (np.zeros(0) if self.depth is None else
               depth_residuals(out, self.depth, self.px_per_m, self.cfg))
        return (*residuals(ren, self.cr, self.cfg), dep)

    def reweight(self, pho: np.ndarray, dep: np.ndarray) -> None:
        """Cauchy IRLS weights (square roots) of the photometric and depth residuals here."""
        self.w_pho = 1.0 / np.sqrt(1.0 + (pho / self.cfg.robust_px) ** 2)
        scale = self.cfg.depth_weight * self.px_per_m * self.cfg.depth_robust_mm / 1000.0
        self.w_dep = 1.0 / np.sqrt(1.0 + (dep / scale) ** 2)

    def vector(self, sil: np.ndarray, pho: np.ndarray, dep: np.ndarray) -> np.ndarray:
        return np.concatenate([sil, pho * self.w_pho, dep * self.w_dep]) / np.sqrt(self.n)

    def prior(self, p: np.ndarray) -> np.ndarray:
        return (self.p0 + p) / self.sigma / np.sqrt(self.n)

    def cost(self, r: np.ndarray, p: np.ndarray) -> float:
        return float(r @ r + self.prior(p) @ self.prior(p))


def _jacobian(lv: _Level, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(N,6) forward differences of the weighted residuals at p (6 renders, 5 with the depth
    held, made side by side)."""
    h = lv.cfg.step_px
    n = 5 if lv.hold_depth else 6                  # a held depth has no column
    ps = [p + h * e for e in np.eye(6)[:n]]
    cols = [(lv.vector(*lv.raw(q, out)) - r) / h for q, out in zip(ps, lv.render_many(ps))]
    return np.stack(cols + [np.zeros_like(r)] * (6 - n), 1)


def level_start(lv: _Level) -> tuple[np.ndarray, float]:
    """(weighted residuals, cost) of a level at its own start (p = 0), its robust weights set
    there."""
    res = lv.raw(np.zeros(6))
    lv.reweight(*res[1:])
    r = lv.vector(*res)
    return r, lv.cost(r, np.zeros(6))


def lm_level(lv: _Level, iterations: int) -> tuple[np.ndarray, float]:
    """Levenberg-Marquardt on one level from p = 0; returns the accepted p and its cost. The
    Jacobian is differenced once, then updated by Broyden's rank-one rule from each trial (one
    render a trial), and differenced again after a rejected trial."""
    cfg, p = lv.cfg, np.zeros(6)
    r, cost = level_start(lv)
    mu = cfg.damping
    J, fresh = _jacobian(lv, p, r), True
    for _ in range(iterations):
        A = J.T @ J + np.diag(1.0 / (lv.sigma ** 2 * lv.n))
        g = J.T @ r + lv.prior(p) / (lv.sigma * np.sqrt(lv.n))
        step = np.linalg.solve(A + mu * np.diag(np.diag(A)), -g)
        if np.abs(step).max() < cfg.min_step_px:
            break                                  # converged (or stalled): nothing to try
        s2 = lv.raw(p + step)
        r2 = lv.vector(*s2)
        c2 = lv.cost(r2, p + step)
        J = J + np.outer(r2 - r - J @ step, step) / (step @ step)     # Broyden
        if lv.hold_depth:
            J[:, 5] = 0.0
        if c2 < cost:
            p, r, cost = p + step, r2, c2
            mu, fresh = mu / 3.0, False
            moved = np.abs(p - lv.p_ref)
            if moved[:2].max() > cfg.rebias_px or moved[2:].max() > cfg.rewarp_px:
                lv.rebias(p)                       # the bias moved with the pose (J holds)
                r = lv.vector(*lv.raw(p))
                cost = lv.cost(r, p)
        elif fresh and mu > 1e3:
            break                                  # no descent even with a fresh Jacobian
        else:
            mu *= 4.0
            if not fresh:
                J, fresh = _jacobian(lv, p, r), True
    return p, cost


def refine_rgb(s: SurfelTensors, obs: Observation, hypotheses: list[tuple[np.ndarray,
               np.ndarray]], cfg: RefineConfig) -> Refined:
    """The refined pose of the best hypothesis (R, t in m): every hypothesis runs the first
    level, the lowest cost runs the others."""
    t0 = time.perf_counter()

    def first_level(Rt: tuple[np.ndarray, np.ndarray]) -> tuple:
        lv = _Level(s, obs, *Rt, *Rt, 0, cfg)
        p, cost = lm_level(lv, cfg.iterations[0])
        return (*lv.pose(p), cost, Rt), lv.renders

    # the hypotheses run side by side (their renders then on one thread each)
    runs = side_by_side(s, first_level, list(hypotheses), cfg.threads)
    renders = sum(n for _, n in runs)
    R, t, cost, (R0, tt0) = min((run for run, _ in runs), key=lambda run: run[2])  # first of ties
    history = [cost]
    for level in range(1, len(cfg.levels)):
        lv = _Level(s, obs, R, t, R0, tt0, level, cfg)
        if cfg.last_level_guard and level == len(cfg.levels) - 1:
            # the coarse levels' pose goes on only if the last level prefers it to the start
            alt = _Level(s, obs, R0, tt0, R0, tt0, level, cfg)
            if level_start(alt)[1] < level_start(lv)[1]:
                lv, alt = alt, lv
            renders += alt.renders                 # the level not taken
        iters = cfg.iterations[level]
        p, cost = lm_level(lv, iters)
        renders += lv.renders
        R, t = lv.pose(p)
        history.append(cost)
    return Refined(R, t, cost, renders, time.perf_counter() - t0, history)
