"""Parameters of `sgpose train-pose`, with the tiny / lite / full presets (CPU-measured sizes
for lite: ResNet-18 layout at widths 32-64-128-256, 128 px ROIs, 32x32 maps, 64-channel head)."""

from __future__ import annotations

from dataclasses import dataclass

from sgpose_cli.steps.config import rule_problems, with_values


@dataclass
class PoseConfig:
    """Defaults of `sgpose train-pose` (the lite preset)."""

    preset: str = "lite"
    """tiny (tests, seconds), lite (CPU) or full (GPU)."""
    in_res: int = 128
    """ROI input side (px); the geometry maps are in_res / 4."""
    widths: tuple = (32, 64, 128, 256)
    """Backbone stage widths."""
    head_ch: int = 64
    """Geometry-head channels."""
    pnp_ch: int = 64
    """Patch-PnP channels."""
    fc: tuple = (256, 128)
    """Patch-PnP fully connected widths."""
    regions: int = 32
    """Surface regions per object (farthest points of the reconstruction)."""
    batch: int = 16
    """ROIs per iteration."""
    iterations: int = 24000
    """Training iterations (lite's). On LM-O (ape, cat, driller; 471 real instances, oracle
    boxes) ADD(S)-0.1d rose with the iterations and not with the images: 1,000 tabletop
    images gave 0.147 / 0.165 / 0.200 at 10,000 / 15,000 / 24,000 iterations, 3,000 images
    0.149 / 0.174 at 10,000 / 15,000. 24,000 take 50 min on 2 AVX-512 cores (0.11-0.12 s per
    iteration) and about 2 h on 2 AVX2 ones (0.30 s), the lite budget (docs/pose.md)."""
    lr: float = 1e-3
    """AdamW learning rate (from scratch)."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    ema_decay: float = 0.0
    """Decay of an exponential moving average of the weights, which model.pt and the validation
    curve then take instead of the last iteration's (0: the last weights; ckpt/last.pt always
    holds both). After n updates the decay is min(ema_decay, (1 + n) / (10 + n)), so the
    average covers about the last n / 9 iterations until the cap. On LM-O at lite's 24,000
    iterations 0.9998 gave ADD(S)-0.1d 0.197 against the last weights' 0.200 (docs/pose.md)."""
    pm_weight: float = 10.0
    """Weight of the point-matching (rotation) loss, points in metres; the other terms keep
    weight 1. GDRNPP's 1 (with an ImageNet-pretrained backbone) leaves the rotation near
    chance for thousands of iterations from scratch: the SITE terms are ~20x larger and share
    Patch-PnP's layers. With 10, Patch-PnP alone on exact correspondences reaches 29 deg in
    1,500 iterations; with 1 it is still at 88 (benchmarks/pose_pnp_gt.py)."""
    warmup: int = 500
    """Linear warm-up iterations (from 0.001 x lr)."""
    flat_frac: float = 0.72
    """Flat share of the run before the cosine decay to 0 (GDRNPP flat_and_anneal)."""
    real_ratio: float = 1.0 / 11.0
    """Share of ROIs from train_real when the export has it (the paper: 10 synthetic : 1)."""
    bg_prob: float = 0.5
    """Background replacement probability."""
    bg_real_ratio: float = 0.0
    """Share of the replaced backgrounds cut from the export's train_real images around
    their annotated objects (the others procedural)."""
    colour_prob: float = 0.8
    """Colour augmentation probability."""
    visib_box: float = 0.0
    """Share of the training ROIs drawn (with the same dynamic zoom-in) around the instance's
    visible box instead of its amodal one. The oracle test boxes (`bbox_visib`) and a
    detector's are visible boxes: around an occluded object the ROI is then smaller and
    off-centre, and the amodal object overflows it, which amodal training ROIs never show."""
    noise: str = "fixed"
    """Sensor noise of the colour augmentation: fixed (sigma uniform in [0, 0.04]) or views
    (each synthetic ROI takes the noise level of a real ROI of the export's train_real, less
    the synthetic ROIs' own, measured after the same zoom: `pose/photometric.py`)."""
    jpeg_prob: float = 0.0
    """Share of the colour-augmented ROIs coded as JPEG at a quality in [60, 95]."""
    val_frac: float = 0.05
    """Synthetic instances held back for the validation curve."""
    val_every: int = 500
    """Iterations between validations."""
    checkpoint_every: int = 200
    """Iterations between checkpoints."""
    seed: int = 0
    """Seed of the sampling, the augmentation and the initialisation."""
    threads: int = 2
    """torch threads."""
    device: str = ""
    """auto, cpu, cuda or cuda:N (empty: $SGPOSE_DEVICE, else auto); bf16 autocast on CUDA."""
    cpu_bf16: bool = False
    """bf16 autocast of the training forward passes on the CPU too (convolutions and products
    in bf16, the losses and the optimiser in float32), for CPUs with native bf16 arithmetic
    (`devices.cpu_native_bf16`; exit 2 on others, where oneDNN emulates it). It changes the
    numbers, so it is off by default and hashed with the run's parameters. On an AMD EPYC
    with avx512_bf16 (2 cores, lite) a step took 147-160 against 172-188 ms in float32."""
    loader_workers: int = 2
    """Processes that load batches ahead (0: one loader thread; -1: the cores less one). On
    the CPU they run at the lowest priority (nice 19), so they fill the cycles the training
    threads leave idle instead of taking theirs (2 cores: 242 against 288 ms per lite
    iteration with the thread, `benchmarks/bench_train.py`)."""
    loader_cache_mb: float = 1024.0
    """Decoded image windows (the part of an instance's image, masks and XYZ crop that its
    ROIs read) that each loading process keeps, MB; 0 decodes every sample's files."""

    def problems(self) -> list[tuple[str, str]]:
        """(key, message) for values training cannot use."""
        rules = [("preset", self.preset in PRESETS, " or ".join(PRESETS)),
                 ("in_res", self.in_res >= 32 and self.in_res % 32 == 0, "a multiple of 32"),
                 ("regions", self.regions >= 1, "at least 1"),
                 ("batch", self.batch >= 1, "at least 1"),
                 ("iterations", self.iterations >= 1, "at least 1"),
                 ("lr", self.lr > 0, "> 0"), ("weight_decay", self.weight_decay >= 0, ">= 0"),
                 ("ema_decay", 0 <= self.ema_decay < 1, "in [0, 1)"),
                 ("pm_weight", self.pm_weight >= 0, ">= 0"),
                 ("flat_frac", 0 <= self.flat_frac <= 1, "in [0, 1]"),
                 ("real_ratio", 0 <= self.real_ratio <= 1, "in [0, 1]"),
                 ("bg_real_ratio", 0 <= self.bg_real_ratio <= 1, "in [0, 1]"),
                 ("visib_box", 0 <= self.visib_box <= 1, "in [0, 1]"),
                 ("noise", self.noise in ("fixed", "views"), "fixed or views"),
                 ("jpeg_prob", 0 <= self.jpeg_prob <= 1, "in [0, 1]"),
                 ("val_frac", 0 <= self.val_frac < 1, "in [0, 1)"),
                 ("checkpoint_every", self.checkpoint_every >= 1, "at least 1"),
                 ("val_every", self.val_every >= 1, "at least 1"),
                 ("loader_workers", self.loader_workers >= -1, ">= -1"),
                 ("loader_cache_mb", self.loader_cache_mb >= 0, ">= 0")]
        return rule_problems(self, rules)


NEUTRAL: dict = {"ema_decay": 0.0}
"""Keys added after runs were trained, at the value that computes what training did before
them: left out of the parameter hashes there (`devices.hashed`), so that adding one leaves
finished runs done and checkpoints resumable."""


PRESETS: dict[str, dict] = {
    "tiny": {"preset": "tiny", "in_res": 64, "widths": (16, 32, 64, 128), "head_ch": 16,
             "pnp_ch": 16, "fc": (64, 32), "regions": 8, "batch": 4, "iterations": 20,
             "warmup": 2, "val_every": 10, "checkpoint_every": 10, "loader_workers": 0},
    "lite": {},
    "full": {"preset": "full", "in_res": 256, "widths": (64, 128, 256, 512), "head_ch": 256,
             "pnp_ch": 128, "fc": (1024, 256), "regions": 64, "batch": 36, "iterations": 40000,
             "lr": 8e-4, "weight_decay": 0.01, "warmup": 1000, "threads": 16,
             "loader_workers": -1},
}


def pose_preset(name: str) -> PoseConfig:
    """The named preset."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r} ({', '.join(PRESETS)})")
    return with_values(PoseConfig(), PRESETS[name])
