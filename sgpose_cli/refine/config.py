"""Parameters of `sgpose refine` (and `eval --model --refine`): the coarse-to-fine RGB
render-and-compare and the RGB-D ICP."""

from __future__ import annotations

from dataclasses import dataclass

from sgpose_cli.steps.config import rule_problems


@dataclass
class RefineConfig:
    """Defaults of `sgpose refine`."""

    levels: tuple = (0.25, 0.5, 1.0)
    """ROI resolutions of the coarse-to-fine render-and-compare, ROI px per image px (1: the
    image's own, where the reconstruction's renders match its masks: coarser renders dilate
    the silhouette by the rasterizer's sub-pixel low-pass), one Levenberg-Marquardt run each."""
    iterations: tuple = (8, 6, 8)
    """Levenberg-Marquardt trials per level (one render each, and 6 for each Jacobian)."""
    blur: tuple = (2.0, 1.0, 0.0)
    """Gaussian blur (ROI px) of render and observation per level: a silhouette misaligned by
    more than its edge's width is linear only once blurred, so the coarse levels take steps of
    several pixels."""
    supersample: int = 4
    """Render px per image px of each level's reference render (its bias map) and of the
    threshold calibration, area-averaged to the image's pixels: the rasterizer's 1 px low-pass
    would otherwise widen the silhouette by about a pixel on each side (`render_coverage`)."""
    rebias_px: float = 0.5
    """The render-domain bias is re-estimated (one supersampled render) when the accepted
    pose has turned out of the image plane this far (ROI px of rim motion) from where it was
    estimated."""
    rewarp_px: float = 2.0
    """The same for the in-plane parameters (turn about the optical axis, shift, depth),
    whose motion the bias follows by a similarity warp (`_Level.bias_at`) in between: on LM-O
    with GT masks 0.90 stay from exact poses and 0.87 come back from 10 deg / 30 mm, where
    a bias held still until any parameter moved 0.5 px gave 0.77 and 0.83."""
    reference_side: int = 384
    """Largest side (px) of a supersampled reference render; the factor drops to fit."""
    last_level_guard: bool = True
    """The last level starts from whichever of the coarse levels' pose and the initial pose
    costs less at its own resolution (one more reference render): on LM-O with GT masks 0.90 >
    0.97 of exact poses stay (the CAD surfels' 0.60 > 0.93), the recoveries from 10 deg / 30 mm
    unchanged."""
    min_side: int = 32
    """Smallest ROI side (px)."""
    max_side: int = 192
    """Largest ROI side (px): a large object is refined below its own resolution."""
    pad: float = 1.5
    """ROI side = pad x the larger side of the box around the pose's projection and the mask."""
    step_px: float = 0.5
    """Finite-difference step of the pose Jacobian, in ROI pixels of silhouette motion."""
    silhouette_weight: float = 1.0
    """Weight of the rendered alpha against the full (amodal) mask."""
    photometric_weight: float = 1.0
    """Weight of the premultiplied render against the image inside the visible mask (RGB in
    [0, 1]), or, without masks, of the render composited over the image."""
    occluded_weight: float = 0.3
    """Silhouette weight outside a visible-only mask, where the object may be hidden."""
    robust_px: float = 0.15
    """Scale of the Cauchy weights of the photometric residuals (RGB units)."""
    prior_px: float = 8.0
    """Width of the prior toward the initial pose, per parameter, in ROI px at resolution 1
    (scaled with each level's)."""
    net_mask_depth: bool = False
    """With our network's masks (`eval --model --refine`, `refine --model`), also fit the
    depth to its full mask; false (default) keeps the network's depth there and refines the
    rest, as without masks. A mask whose area is a times the object's puts the fitted object
    about sqrt(a) too near (`pose_diagnose.py`'s full_area: 0.77-1.08 on real LM-O), and on
    LM-O at 8,000 iterations fitting the depth took ADD(S)-0.1d from 0.073 to 0.042, keeping it
    to 0.075 (docs/refine.md)."""
    file_mask_depth: bool = False
    """With the masks of a segmentation file (`refine --masks FILE`, visible masks as CNOS
    writes), also fit the depth to them; false (default) keeps the start's depth and refines
    the rest, as with our network's masks. A visible silhouette cannot tell an object that is
    far from one that is partly hidden, and the occlusion down-weighting lets the render spill
    past the mask. On LM-O, from the `--box-fit` poses of the 24,000-iteration network, the
    GT visible masks as a file gave ADD(S)-0.1d 0.237 with the depth fitted and 0.342 held
    (the ape 0.067 against 0.393; Proj@5px 0.713 / 0.701; the starts 0.310, docs/refine.md).
    Measured depth (`--depth`) is fitted either way."""
    net_mask_turn_px: float = 2.0
    """With our network's masks, the prior's width (ROI px at resolution 1, as `prior_px`) on
    the three rotation parameters; 0: `prior_px`. Its masks turn an exact pose more than they
    correct a wrong one. On LM-O with the 24,000-iteration lite network's masks (300 real
    instances of ape, cat and driller), 2 px against `prior_px`: 0.96 of exact poses kept
    (0.92), 0.32 back from 10 deg / 30 mm (0.30); `eval --model --refine` ADD(S)-0.1d 0.193
    (0.179; the network alone 0.200), `--box-fit --refine` 0.310 either way. (With a
    2,000-iteration network, 20 deg off, the masks turned its own poses for the better: 0.087
    at `prior_px`, 0.054 at 2 px.)"""
    net_mask_min_visible: float = 0.9
    """With our network's masks, an estimate is refined only where its predicted visible mask
    holds at least this share of its predicted full mask (summed probabilities); the others
    keep the network's pose or go without masks (`occluded_without_masks`). Under occlusion
    its masks turn a pose away: on LM-O (the front-occluder lite network, 471 real instances)
    refinement raised the median rotation error of the instances below 0.7 visible (per
    object and visibility bin) from 30-66 to 43-96 deg, and lowered it above 0.9 visible
    (13-16 to 8-14 deg). At 0.9 (74 % refined, the others kept)
    ADD(S)-0.1d 0.084 > 0.089, Proj@5px 0.283 > 0.292, MSSD 0.221 > 0.232, MSPD 0.521 > 0.557
    against refining all (docs/refine.md); 0 refines all."""
    occluded_without_masks: bool = True
    """With our network's masks, an estimate that they call occluded (`net_mask_min_visible`)
    is refined without masks (the colour posterior, the depth held) instead of being left as
    it is. On LM-O (the 300 instances of `net_mask_turn_px`) 0.95 of exact poses kept (0.96
    left), 0.42 back from 10 deg / 30 mm (0.32; 39 % of these starts are called occluded);
    `eval --model --refine` 0.196 (0.193), `--box-fit --refine` 0.312 (0.310)."""
    box_min_visible: float = 0.8
    """`eval --model --box-fit`: an estimate's translation is fitted to its box only where its
    predicted visible mask holds at least this share of its predicted full mask (a box cut
    by an occluder is not the object's extent). On LM-O (1,000 tabletop images; 471 real
    instances, oracle boxes) ADD(S)-0.1d at 0.7 / 0.8 / 0.85 / 0.9 / 0.95 and fitting all was
    0.268 / 0.271 / 0.273 / 0.264 / 0.247 / 0.270 with the 15,000-iteration network (0.165
    alone), 0.292 / 0.292 / 0.286 / 0.278 / 0.265 / 0.292 with the 24,000-iteration one (0.200
    alone), the box alone; weighed (`box_noise_px` 0.5) on the 24,000-iteration network 0.315 /
    0.312 / 0.310 / 0.298 at 0 / 0.7 / 0.8 / 0.9. 0.8 is on every plateau; fitting the
    occluded too gains half a point there (docs/notes/pose-measurements.md)."""
    box_noise_px: float = 0.5
    """`--box-fit`: the expected error of each box side (px), against which the box is weighed
    with the network's translation (`box_prior_px`, `box_prior_depth`); 0 fits the box alone.
    Set it to the detector's: on LM-O (24,000-iteration network, 0.200 alone) with the box
    sides moved by noise of 0 / 1 / 2 / 4 px and this set to 0.5 / 1 / 2 / 4, ADD(S)-0.1d was
    0.310 / 0.264 / 0.220 / 0.214 (the network alone on the same boxes 0.200 / 0.204 / 0.189 /
    0.198); left at 0.5 on boxes 2 / 4 px off it was 0.192 / 0.137 (docs/refine.md)."""
    box_prior_px: float = 4.0
    """`--box-fit`: the network's expected centre error (px; 4.4 px on real LM-O)."""
    box_prior_depth: float = 0.03
    """`--box-fit`: the network's expected relative depth error (its real LM-O quartiles span
    3-5 % of the depth)."""
    refine_box_fitted: bool = False
    """`eval --model --box-fit --refine`: whether an estimate fitted to its box is then refined
    with our network's masks (the others are refined as without `--box-fit`). On LM-O (the
    24,000-iteration lite network, 471 real instances, oracle boxes) refining the 305 fitted
    estimates that pass `net_mask_min_visible` made 2 of them correct and 19 wrong: ADD(S)-0.1d
    0.310 > 0.276, Proj@5px 0.537 > 0.480; with the box's lateral position held, the rotation
    held, one start only, or the photometric or silhouette term alone, 0.266-0.288
    (docs/refine.md)."""
    net_mask_colour: bool = True
    """With our network's masks, fuse each with the colour posterior of the image (`region.fuse`,
    the product of their odds: where the network is unsure, the colours decide, where the
    colours are ambiguous, the network). On LM-O with the 3,000-iteration network's masks, 20
    real instances each of ape, cat and driller: 0.70 > 0.82 of exact poses kept, 0.25 > 0.37
    back from 10 deg / 30 mm; `eval --model --refine` on the 471 instances Proj@5px 0.164 >
    0.208 at equal ADD(S)-0.1d (docs/refine.md). Off where `colour_bins` is 0."""
    depth_weight: float = 1.0
    """Weight of the rendered depth against the observed one (RGB-D, `--depth`), whose
    residuals are in ROI px of the silhouette motion that the same depth error gives; 0 leaves
    the depth to the ICP before the render-and-compare."""
    depth_robust_mm: float = 10.0
    """Scale of the Cauchy weights of the depth residuals (mm): occluders and sensor holes."""
    nomask_prior_px: float = 2.0
    """The prior's width without any mask and without the colour term (`colour_bins` 0),
    where depth is also held: the photometric term alone pulls real images' poses away (the
    render's colours are not the image's)."""
    colour_bins: int = 16
    """Without masks, the bins per RGB channel of the colour histograms whose posterior
    P(object | colour) stands in for the full mask (`region.py`, PWP3D's and RBOT's region
    term; also what `net_mask_colour` fuses with our network's masks); 0: no region term (the
    photometric term alone, the depth held). On LM-O without
    masks, 20 real instances each of ape, cat and driller, from 10 deg / 30 mm: 0.00 > 0.45
    back within ADD(S)-0.1d, 1.00 > 0.98 of exact poses kept (docs/refine.md)."""
    colour_weight: float = 1.0
    """Weight of the rendered alpha against the colour posterior (no masks)."""
    colour_ring: float = 2.0
    """The background colours come from the ring between the ROI square and one this many
    times as wide."""
    colour_prior_px: float = 4.0
    """The prior's width (as `prior_px`) with the colour posterior, on the shift (on the cat,
    3 px brought back 0.35 from 10 deg / 30 mm, 4 px 0.50)."""
    colour_turn_prior_px: float = 1.0
    """The same for the three rotation parameters: a roundish object's colour silhouette
    barely constrains its turn, and the posterior's noise turns an exact pose (at 4 px by
    6.5 deg in the median on LM-O, at 2 px by 3.2, at 1 px by 1.1, with the same recoveries)."""
    colour_occluded_weight: float = 0.5
    """Weight of the colour residual where the render shows the object and the posterior
    does not: an occluder may hide it there (as `occluded_weight` for a visible mask). On
    LM-O without masks, 20 instances each of ape, cat, driller: 1.0 kept 0.95 of exact poses
    and brought back 0.40 from 10 deg / 30 mm, 0.5 0.98 and 0.45, 0.3 0.98 and 0.42."""
    colour_depth: bool = False
    """Also fit the depth to the colour posterior; false holds it, as without masks: the
    posterior's rim lies a pixel or two inside the object's, and fitted to it the depth ran
    off (0.33 of exact LM-O poses kept)."""
    damping: float = 1e-3
    """Initial Levenberg-Marquardt damping (times the diagonal of J^T J)."""
    min_step_px: float = 0.05
    """A level stops when the accepted step moves less than this (ROI px)."""
    icp_iterations: int = 20
    """Point-to-plane ICP iterations on the depth (RGB-D)."""
    icp_trim: float = 0.8
    """Share of the closest correspondences ICP keeps."""
    icp_max_dist_mm: float = 20.0
    """Correspondences farther than this are dropped (mm), from the second half of the ICP
    iterations on."""
    icp_start_dist_mm: float = 60.0
    """The first ICP iteration's correspondence gate (mm), narrowed linearly to
    `icp_max_dist_mm` over the first half (`icp.icp_gate_mm`): on the export's synthetic cat
    with GT masks from 20 deg / 60 mm, ICP alone 0.38 > 0.65 correct (0.77 at 40 iterations)."""
    threads: int = 2
    """torch threads, and on CPU the renders made side by side (a Jacobian's, the hypotheses'
    first levels), each then on one thread; 1 renders one at a time on numba's threads."""
    device: str = ""
    """auto, cpu, cuda or cuda:N (empty: $SGPOSE_DEVICE, else auto) of the renders."""

    def problems(self) -> list[tuple[str, str]]:
        """(key, message) for values the refiner cannot use."""
        rules = [("levels", len(self.levels) >= 1 and all(0 < float(s) <= 4 for s in self.levels),
                  "one or more ROI resolutions in (0, 4]"),
                 ("min_side", self.min_side >= 8, "at least 8 px"),
                 ("supersample", self.supersample >= 1, "at least 1"),
                 ("rebias_px", self.rebias_px > 0, "> 0"),
                 ("rewarp_px", self.rewarp_px > 0, "> 0"),
                 ("reference_side", self.reference_side >= 16, "at least 16 px"),
                 ("max_side", self.max_side >= self.min_side, ">= min_side"),
                 ("iterations", len(self.iterations) == len(self.levels)
                  and all(int(n) >= 0 for n in self.iterations), "one count >= 0 per level"),
                 ("blur", len(self.blur) == len(self.levels)
                  and all(float(b) >= 0 for b in self.blur), "one sigma >= 0 per level"),
                 ("pad", self.pad >= 1.0, ">= 1"), ("step_px", self.step_px > 0, "> 0"),
                 ("silhouette_weight", self.silhouette_weight >= 0, ">= 0"),
                 ("photometric_weight", self.photometric_weight >= 0, ">= 0"),
                 ("occluded_weight", self.occluded_weight >= 0, ">= 0"),
                 ("robust_px", self.robust_px > 0, "> 0"), ("prior_px", self.prior_px > 0, "> 0"),
                 ("net_mask_turn_px", self.net_mask_turn_px >= 0, ">= 0"),
                 ("net_mask_min_visible", 0 <= self.net_mask_min_visible <= 1, "in [0, 1]"),
                 ("box_min_visible", 0 <= self.box_min_visible <= 1, "in [0, 1]"),
                 ("box_noise_px", self.box_noise_px >= 0, ">= 0"),
                 ("box_prior_px", self.box_prior_px > 0, "> 0"),
                 ("box_prior_depth", self.box_prior_depth > 0, "> 0"),
                 ("depth_weight", self.depth_weight >= 0, ">= 0"),
                 ("depth_robust_mm", self.depth_robust_mm > 0, "> 0"),
                 ("nomask_prior_px", self.nomask_prior_px > 0, "> 0"),
                 ("colour_bins", 0 <= self.colour_bins <= 64, "in [0, 64]"),
                 ("colour_weight", self.colour_weight >= 0, ">= 0"),
                 ("colour_ring", self.colour_ring > 1, "> 1"),
                 ("colour_prior_px", self.colour_prior_px > 0, "> 0"),
                 ("colour_occluded_weight", self.colour_occluded_weight >= 0, ">= 0"),
                 ("colour_turn_prior_px", self.colour_turn_prior_px > 0, "> 0"),
                 ("damping", self.damping > 0, "> 0"), ("min_step_px", self.min_step_px >= 0,
                                                          ">= 0"),
                 ("icp_iterations", self.icp_iterations >= 0, ">= 0"),
                 ("icp_trim", 0 < self.icp_trim <= 1, "in (0, 1]"),
                 ("icp_max_dist_mm", self.icp_max_dist_mm > 0, "> 0"),
                 ("icp_start_dist_mm", self.icp_start_dist_mm > 0, "> 0"),
                 ("threads", self.threads >= 1, "at least 1")]
        return rule_problems(self, rules)
