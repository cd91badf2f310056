"""Reconstruction config: every milestone is a fraction of the total iterations, so the 30k GPU
schedule of 2DGS/SGPose and the short CPU preset keep the same shape.

Constants: paper (../shared/paper/sgpose.tex, "Implementation details": 4,096-point cuboid,
lambda1 = 1e4 from 3,000, lambda2 = 0.005 from 7,000, warping at 4,999 with 2 views per view
and a 40 % share, rot N(0, 15 deg) capped at 45 deg, t N(0, (0.01, 0.01, 0.05)) m);
2DGS defaults (reconstruction-2dgs.md section 3: learning rates, densification, opacity reset).
"""

from __future__ import annotations

from dataclasses import dataclass

FULL = 30000.0  # the paper's / 2DGS's schedule length, to express milestones as fractions


@dataclass
class ReconConfig:
    """Parameters of `sgpose reconstruct` (CPU preset defaults)."""

    preset: str = "cpu"
    iterations: int = 3000
    resolution: int = 0            # side of the training crop (px); 0 = native crop size
    min_resolution: int = 384      # with resolution 0: smaller native crops are upsampled to
    #                                this (LM-O crops are 72-279 px; docs/reconstruct.md)
    crop_pad: float = 0.15         # crop = mask bbox grown by this share on each side
    seed: int = 0
    # initialisation
    init: str = "cuboid"           # cuboid (carved from the masks) | sfm (pycolmap)
    n_init: int = 4096
    carve_grid: int = 64
    carve_margin: float = 0.10     # the carved box is enlarged by 10 %
    init_opacity: float = 0.1      # 2DGS create_from_pcd
    init_scale_mult: float = 0.5   # sigma = this x the RMS distance to the 3 nearest points
    sh_degree: int = 1
    sh_every: float = 1000 / FULL  # raise the active SH degree this often
    # optimiser (2DGS), xyz lr scaled by the camera extent, decaying 100x
    lr_means: float = 1e-5         # 2DGS: 1.6e-4 -> 1.6e-6 (the gpu preset); see preset()
    lr_means_final: float = 1e-7
    lr_sh0: float = 0.0025
    lr_shN: float = 0.0025 / 20
    lr_opacity: float = 0.05
    lr_scales: float = 0.005
    lr_quats: float = 0.001
    # losses
    lambda_dssim: float = 0.2
    random_background: bool = True  # random colour outside the mask, per iteration
    geo: bool = True
    lambda_geo: float = 1e4
    geo_from: float = 3000 / FULL
    normal: bool = True
    lambda_normal: float = 0.005
    normal_from: float = 7000 / FULL
    # synthetic view warping
    warp: bool = True
    warp_at: float = 0.5           # paper 4999 / FULL (gpu preset); 3k its: see preset()
    warp_per_view: int = 2
    warp_share: float = 0.4
    warp_until: float = 1.0        # warp views are drawn up to this fraction (1.0 = to the end)
    warp_densify: bool = True      # warp renders add to the densification statistics
    warp_depth_tol: float = 0.0    # > 0: warp only pixels whose alpha and peak depths agree
    #                                within this share of the object's size (0 = all pixels)
    warp_rot_std_deg: float = 15.0
    warp_rot_max_deg: float = 45.0
    warp_t_std_m: tuple = (0.01, 0.01, 0.05)
    # densification (2DGS), size thresholds relative to the object's carved box diagonal
    densify_from: float = 500 / FULL
    densify_until: float = 15000 / FULL
    densify_every: int = 100       # iterations (an interval that gathers statistics)
    densify_grad: float = 2e-4
    percent_dense: float = 0.01
    split_size_frac: float = 0.0   # > 0: split any surfel with sigma above this x box diagonal
    prune_opacity: float = 0.05
    max_screen_frac: float = 0.15  # prune surfels wider (3-sigma radius) than this x crop size
    max_world_frac: float = 0.1
    opacity_reset_every: float = 0.0   # 0 = no opacity resets (2DGS: 3000 / FULL, gpu preset)
    big_prune_from: float = 1.0    # screen / world size pruning starts here; 1.0 = never
    #                                (2DGS: after the first reset interval, 3000 / FULL: gpu)
    max_surfels: int = 60000
    # online floater pruning (alpha depth vs peak depth, SparseGS rule)
    prune: bool = True
    prune_at: tuple = (0.3, 0.5, 0.7)
    prune_percentile: float = 90.0
    prune_power: float = -4.0
    prune_mode: str = "peak"       # peak: the max-weight surfel of each candidate pixel;
    #                                  front: SparseGS, every surfel from the first through the peak
    # interior pruning (not in the paper; docs/reconstruct.md): at these fractions, drop surfels
    # whose centre lies more than interior_tol x the box diagonal behind the rendered (median
    # depth) surface in every given view that sees it over the object
    interior_prune: bool = True
    interior_at: tuple = (0.3, 0.5, 0.7)
    interior_tol: float = 0.01
    # after training, hull pruning (not in the paper; docs/reconstruct.md): drop surfels whose
    # centre projects more than this many px outside the full mask of a given view, i.e. into
    # space that view sees empty
    hull_prune: bool = True
    hull_margin_px: float = 1.5
    # after training: drop surfels that no given view sees (blend weight summed over the view's
    # pixels below this, in px, in every view): hidden interior surfels change no render
    hidden_weight_px: float = 0.1
    # bookkeeping
    checkpoint_every: int = 250
    log_every: int = 10

    def problems(self) -> list[tuple[str, str]]:
        """(key, message) for values that would silently switch a part off or make no sense."""
        out = []
        if self.iterations < 1:
            out.append(("iterations", f"must be at least 1, got {self.iterations}"))
        for k in ("geo_from", "normal_from", "warp_at", "warp_until",
                  "warp_share", "densify_from", "densify_until", "big_prune_from"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                out.append((k, f"must be a fraction of the run in [0, 1], got {getattr(self, k)}"))
        if any(not 0.0 <= f <= 1.0 for f in self.prune_at):
            out.append(("prune_at", f"must be fractions of the run in [0, 1], got "
                                      f"{list(self.prune_at)}"))
        if any(not 0.0 <= f <= 1.0 for f in self.interior_at):
            out.append(("interior_at", f"must be fractions of the run in [0, 1], got "
                                         f"{list(self.interior_at)}"))
        if self.interior_tol < 0:
            out.append(("interior_tol", f"must be >= 0 (a share of the object's size), got "
                                        f"{self.interior_tol}"))
        if self.hull_margin_px < 0:
            out.append(("hull_margin_px", f"must be >= 0 px, got {self.hull_margin_px} (a "
                                          "negative margin would prune surfels inside the masks)"))
        if self.warp and self.warp_until < self.warp_at:
            out.append(("warp_until", f"{self.warp_until} is before warp_at {self.warp_at}: no "
                                      "synthetic view would be used (use --no-warp)"))
        return out

    def at(self, frac: float) -> int:
        """The iteration of a milestone given as a fraction of the total."""
        return max(1, int(round(frac * self.iterations)))


def preset(name: str) -> ReconConfig:
    """The `cpu` preset (3k iterations, native crops of at least 384 px, SH 1) or the paper's
    `gpu` schedule.

    The cpu preset departs from 2DGS where a 3k-iteration sparse-view run measured better on
    LM-O (docs/reconstruct.md, "CPU preset"): a 16x lower xyz learning rate (centres that
    drift fit the 10 images off the surface), no opacity resets (a reset every 300 iterations
    leaves too few steps to recover), no size pruning that 2DGS ties to the first reset,
    small crops upsampled to 384 px (the filter and densify threshold are in pixels), and
    synthetic views warped at half the run, once densification has ended (at 4999 / 30000 a
    3k run warps the depth of iteration 500, and the warp renders then drive densification).
    The gpu preset keeps the 2DGS / paper values.
    """
    if name == "cpu":
        return ReconConfig()
    if name == "gpu":
        return ReconConfig(preset="gpu", iterations=30000, resolution=0, min_resolution=0,
                           sh_degree=3,
                           checkpoint_every=2000, lr_means=1.6e-4, lr_means_final=1.6e-6,
                           opacity_reset_every=3000 / FULL, big_prune_from=3000 / FULL,
                           warp_at=4999 / FULL)
    raise ValueError(f"unknown preset {name!r} (cpu or gpu)")
