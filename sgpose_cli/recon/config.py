"""Reconstruction config: nested groups (data, seeding, optim, loss, warping, densify, pruning),
every milestone a fraction of the total iterations, so the 30k GPU schedule of 2DGS / SGPose and
the short CPU preset keep the same shape.

Constants: the SGPose paper, "Implementation details" (4,096-point cuboid, lambda1 = 1e4 from
3,000, lambda2 = 0.005 from 7,000, warping at 4,999 with 2 views per view and a 40 % share,
rotation N(0, 15 deg) capped at 45 deg, translation N(0, (0.01, 0.01, 0.05)) m); 2DGS
`arguments/__init__.py` (OptimizationParams: learning rates, densification, opacity reset).

Leaf names are unique across groups: they are the keys of `sgpose.toml` (`[reconstruct]`, or a
group's sub-table such as `[reconstruct.warping]`), of SGPOSE_RECONSTRUCT_<KEY> and of the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sgpose_cli.steps.config import rule_problems, with_values

FULL = 30000.0  # the paper's / 2DGS's schedule length, to express milestones as fractions


@dataclass
class DataConfig:
    """How the given views become training crops."""

    resolution: int = 0
    """Side of the square training crop (px); 0 = the native crop size."""
    min_resolution: int = 384
    """With resolution 0, smaller native crops are upsampled to this (LM-O crops: 72-279 px)."""
    crop_pad: float = 0.15
    """The crop is the mask's bounding box grown by this share on each side."""


@dataclass
class SeedingConfig:
    """The initial surfels."""

    init: str = "cuboid"
    """cuboid: random points in the box carved from the masks (the paper); sfm: pycolmap."""
    n_init: int = 4096
    """Number of initial points (paper: 4,096)."""
    carve_grid: int = 64
    """Voxels per side of the carving grid."""
    carve_margin: float = 0.10
    """The carved box is enlarged by this share."""
    init_opacity: float = 0.1
    """Initial opacity (2DGS create_from_pcd)."""
    init_scale_mult: float = 0.5
    """Initial sigma = this x the RMS distance to the 3 nearest points."""


@dataclass
class OptimConfig:
    """Adam learning rates per tensor (2DGS) and the SH schedule."""

    sh_degree: int = 1
    """Highest SH degree trained."""
    sh_every: float = 1000 / FULL
    """The active SH degree rises by one this often (fraction of the run)."""
    lr_means: float = 1e-5
    """Centre learning rate x the camera extent at the start (2DGS: 1.6e-4, the gpu preset)."""
    lr_means_final: float = 1e-7
    """Centre learning rate at the end (log-linear decay; 2DGS: 1.6e-6)."""
    lr_sh0: float = 0.0025
    """Learning rate of the DC colour."""
    lr_shN: float = 0.0025 / 20
    """Learning rate of the higher SH bands."""
    lr_opacity: float = 0.05
    """Learning rate of the opacity logits."""
    lr_scales: float = 0.005
    """Learning rate of the log scales."""
    lr_quats: float = 0.001
    """Learning rate of the rotations."""


@dataclass
class LossConfig:
    """L = L_image + L_warp + lambda_geo L_geo + lambda_normal L_normal (paper, eq. 9)."""

    lambda_dssim: float = 0.2
    """Weight of the D-SSIM term in L_image."""
    random_background: bool = True
    """A random colour outside the mask, each iteration (the render uses the same)."""
    geo: bool = True
    """Use the depth-distortion term L_geo."""
    lambda_geo: float = 1e4
    """lambda1 of the paper."""
    geo_from: float = 3000 / FULL
    """L_geo starts at this fraction of the run."""
    normal: bool = True
    """Use the normal-consistency term L_normal."""
    lambda_normal: float = 0.005
    """lambda2 of the paper."""
    normal_from: float = 7000 / FULL
    """L_normal starts at this fraction of the run."""


@dataclass
class WarpConfig:
    """Online synthetic view warping (paper, "Synthetic View Warping")."""

    warp: bool = True
    """Warp synthetic views from the rendered depth."""
    warp_at: float = 0.5
    """When the views are warped (paper: 4999 / FULL, the gpu preset)."""
    warp_per_view: int = 2
    """Synthetic views per given view."""
    warp_share: float = 0.4
    """Share of the iterations that draw a synthetic view."""
    warp_until: float = 1.0
    """Synthetic views are drawn up to this fraction of the run."""
    warp_densify: bool = True
    """Renders of synthetic views add to the densification statistics."""
    warp_depth_tol: float = 0.0
    """> 0: warp only pixels whose alpha and peak depths agree within this share of the
    object's size (0 = every pixel)."""
    warp_rot_std_deg: float = 15.0
    """Std of the random rotation (deg)."""
    warp_rot_max_deg: float = 45.0
    """Cap of the random rotation (deg)."""
    warp_t_std_m: tuple = (0.01, 0.01, 0.05)
    """Std of the random translation per camera axis (m)."""


@dataclass
class DensifyConfig:
    """2DGS adaptive density control; sizes relative to the carved box diagonal."""

    densify_from: float = 500 / FULL
    """Densification starts at this fraction of the run."""
    densify_until: float = 15000 / FULL
    """Densification stops at this fraction of the run."""
    densify_every: int = 100
    """Iterations between densifications (each gathers statistics)."""
    densify_grad: float = 2e-4
    """Screen-space gradient threshold for clone / split."""
    percent_dense: float = 0.01
    """Clone below, split above this x box diagonal."""
    split_size_frac: float = 0.0
    """> 0: split any surfel with sigma above this x box diagonal, gradient or not."""
    prune_opacity: float = 0.05
    """Surfels below this opacity are pruned at densification."""
    max_screen_frac: float = 0.15
    """Prune surfels wider (3-sigma radius) than this x crop size (from big_prune_from)."""
    max_world_frac: float = 0.1
    """Prune surfels larger than this x box diagonal (from big_prune_from)."""
    opacity_reset_every: float = 0.0
    """Opacity reset interval (fraction of the run); 0 = none (2DGS: 3000 / FULL, gpu)."""
    big_prune_from: float = 1.0
    """Size pruning starts here; 1.0 = never (2DGS: 3000 / FULL, the gpu preset)."""
    max_surfels: int = 60000
    """Densification stops adding beyond this count."""


@dataclass
class PruneConfig:
    """Online floater pruning (paper, "Geometric-consistency Guided Online Pruning") and this
    project's interior, hull and hidden-surfel pruning (docs/reconstruct.md)."""

    prune: bool = True
    """Online floater pruning from alpha-blended vs peak depth."""
    prune_at: tuple = (0.3, 0.5, 0.7)
    """Floater-pruning rounds (fractions of the run)."""
    prune_percentile: float = 90.0
    """Candidate pixels: depth disagreement above this percentile."""
    prune_power: float = -4.0
    """front mode: surfels with exponent -rho/2 above this are pruned."""
    prune_mode: str = "peak"
    """peak: the max-weight surfel of each candidate pixel; front: SparseGS, every surfel from
    the first through the peak."""
    interior_prune: bool = True
    """Drop centres behind the rendered (median-depth) surface in every view that sees them."""
    interior_at: tuple = (0.3, 0.5, 0.7)
    """Interior-pruning rounds (fractions of the run)."""
    interior_tol: float = 0.01
    """How far behind the surface (share of the box diagonal) a centre must lie."""
    hull_prune: bool = True
    """After training: drop centres that project outside a given view's full mask."""
    hull_margin_px: float = 1.5
    """How far outside the mask (px) a centre must project."""
    hidden_weight_px: float = 0.1
    """After training: drop surfels whose blend weight (px) is below this in every view."""


@dataclass
class ReconConfig:
    """Parameters of `sgpose reconstruct` (CPU preset defaults)."""

    preset: str = "cpu"
    """Which preset the defaults came from (cpu or gpu)."""
    iterations: int = 3000
    """Total iterations; every milestone is a fraction of this."""
    seed: int = 0
    """Seed of the initial points, the view order and the warps."""
    checkpoint_every: int = 250
    """Iterations between checkpoints (an interrupted run resumes from the last)."""
    log_every: int = 10
    """Iterations between training-log records."""
    device: str = ""
    """auto, cpu, cuda or cuda:N (empty: $SGPOSE_DEVICE, else auto); CUDA renders the
    iterations with the PyTorch rasterizer."""
    data: DataConfig = field(default_factory=DataConfig)
    """Training crops."""
    seeding: SeedingConfig = field(default_factory=SeedingConfig)
    """Initial surfels."""
    optim: OptimConfig = field(default_factory=OptimConfig)
    """Learning rates."""
    loss: LossConfig = field(default_factory=LossConfig)
    """Loss terms."""
    warping: WarpConfig = field(default_factory=WarpConfig)
    """Synthetic view warping."""
    densify: DensifyConfig = field(default_factory=DensifyConfig)
    """Densification."""
    pruning: PruneConfig = field(default_factory=PruneConfig)
    """Pruning passes."""

    def problems(self) -> list[tuple[str, str]]:
        """(key, message) for values that would silently switch a part off or make no sense."""
        out = _range_problems(self)
        lo, wp, dn, pr = self.loss, self.warping, self.densify, self.pruning
        for k, v in (("geo_from", lo.geo_from), ("normal_from", lo.normal_from),
                     ("warp_at", wp.warp_at), ("warp_until", wp.warp_until),
                     ("warp_share", wp.warp_share), ("densify_from", dn.densify_from),
                     ("densify_until", dn.densify_until), ("big_prune_from", dn.big_prune_from)):
            if not 0.0 <= v <= 1.0:
                out.append((k, f"must be a fraction of the run in [0, 1], got {v}"))
        for k, fs in (("prune_at", pr.prune_at), ("interior_at", pr.interior_at)):
            if any(not 0.0 <= f <= 1.0 for f in fs):
                out.append((k, f"must be fractions of the run in [0, 1], got {list(fs)}"))
        if pr.interior_tol < 0:
            out.append(("interior_tol", f"must be >= 0 (a share of the object's size), got "
                                        f"{pr.interior_tol}"))
        if pr.hull_margin_px < 0:
            out.append(("hull_margin_px", f"must be >= 0 px, got {pr.hull_margin_px} (a "
                                          "negative margin would prune surfels inside the masks)"))
        if wp.warp and wp.warp_until < wp.warp_at:
            out.append(("warp_until", f"{wp.warp_until} is before warp_at {wp.warp_at}: no "
                                      "synthetic view would be used (use --no-warp)"))
        return out

    def at(self, frac: float) -> int:
        """The iteration of a milestone given as a fraction of the total."""
        return max(1, int(round(frac * self.iterations)))


def _range_problems(c: ReconConfig) -> list[tuple[str, str]]:
    """Values outside the range their part can use (each key once, in field order)."""
    d, sd, o, lo, w, dn, pr = (c.data, c.seeding, c.optim, c.loss, c.warping, c.densify,
                               c.pruning)
    rules = [
        ("preset", c.preset in PRESETS, f"one of {', '.join(PRESETS)}"),
        ("iterations", c.iterations >= 1, "at least 1"),
        ("checkpoint_every", c.checkpoint_every >= 1, "at least 1"),
        ("log_every", c.log_every >= 1, "at least 1"),
        ("resolution", d.resolution == 0 or d.resolution >= 16, "0 (native) or at least 16 px"),
        ("min_resolution", d.min_resolution >= 0, ">= 0 px"),
        ("crop_pad", d.crop_pad >= 0, ">= 0"),
        ("init", sd.init in ("cuboid", "sfm"), "cuboid or sfm"),
        ("n_init", sd.n_init >= 16, "at least 16 points"),
        ("carve_grid", sd.carve_grid >= 8, "at least 8 voxels per side"),
        ("carve_margin", sd.carve_margin >= 0, ">= 0"),
        ("init_opacity", 0 < sd.init_opacity < 1, "in (0, 1)"),
        ("init_scale_mult", sd.init_scale_mult > 0, "> 0"),
        ("sh_degree", 0 <= o.sh_degree <= 3, "0 to 3"),
        ("sh_every", 0 < o.sh_every <= 1, "a fraction of the run in (0, 1]"),
        *[(k, getattr(o, k) > 0, "> 0") for k in ("lr_means", "lr_means_final", "lr_sh0",
                                                  "lr_shN", "lr_opacity", "lr_scales",
                                                  "lr_quats")],
        *[(k, getattr(lo, k) >= 0, ">= 0") for k in ("lambda_dssim", "lambda_geo",
                                                     "lambda_normal")],
        ("lambda_dssim", lo.lambda_dssim <= 1, "<= 1 (a share of L_image)"),
        ("warp_per_view", w.warp_per_view >= 0, ">= 0"),
        ("warp_depth_tol", w.warp_depth_tol >= 0, ">= 0"),
        ("warp_rot_std_deg", w.warp_rot_std_deg >= 0, ">= 0 deg"),
        ("warp_rot_max_deg", w.warp_rot_max_deg >= 0, ">= 0 deg"),
        ("warp_t_std_m", len(w.warp_t_std_m) == 3 and min(w.warp_t_std_m) >= 0,
         "three values >= 0 (m)"),
        ("densify_every", dn.densify_every >= 1, "at least 1"),
        *[(k, getattr(dn, k) >= 0, ">= 0") for k in ("densify_grad", "percent_dense",
                                                     "split_size_frac")],
        ("prune_opacity", 0 <= dn.prune_opacity < 1, "in [0, 1)"),
        ("max_screen_frac", dn.max_screen_frac > 0, "> 0"),
        ("max_world_frac", dn.max_world_frac > 0, "> 0"),
        ("opacity_reset_every", 0 <= dn.opacity_reset_every <= 1, "a fraction in [0, 1]"),
        ("max_surfels", dn.max_surfels >= 256, "at least 256"),
        ("prune_percentile", 0 <= pr.prune_percentile <= 100, "in [0, 100]"),
        ("prune_mode", pr.prune_mode in ("peak", "front"), "peak or front"),
        ("hidden_weight_px", pr.hidden_weight_px >= 0, ">= 0 px"),
    ]
    return rule_problems(c, rules)


# The presets as overrides of the defaults (leaf keys). The cpu preset departs from 2DGS where
# a 3k-iteration sparse-view run measured better on LM-O (docs/reconstruct.md, "CPU preset"): a
# 16x lower xyz learning rate (centres that drift fit the 10 images off the surface), no
# opacity resets (a reset every 300 iterations leaves too few steps to recover), no size
# pruning (2DGS ties it to the first reset), small crops upsampled to 384 px (the filter and
# the densify threshold are in pixels), and warping at half the run, once densification has
# ended. The gpu preset keeps the 2DGS / paper values.
PRESETS: dict[str, dict] = {
    "cpu": {},
    "gpu": {"preset": "gpu", "iterations": 30000, "resolution": 0, "min_resolution": 0,
            "sh_degree": 3, "checkpoint_every": 2000, "lr_means": 1.6e-4,
            "lr_means_final": 1.6e-6, "opacity_reset_every": 3000 / FULL,
            "big_prune_from": 3000 / FULL, "warp_at": 4999 / FULL},
}


def recon_config(**values) -> ReconConfig:
    """The cpu defaults with leaf keys overridden (`recon_config(iterations=300, warp=False)`)."""
    return with_values(ReconConfig(), values)


def preset(name: str) -> ReconConfig:
    """The `cpu` preset (3k iterations, native crops of at least 384 px, SH 1) or the paper's
    `gpu` schedule (PRESETS)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r} ({' or '.join(PRESETS)})")
    return recon_config(**PRESETS[name])
