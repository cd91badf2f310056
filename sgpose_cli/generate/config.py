"""Parameters of `sgpose render-occluded` (defaults: a small tabletop set, minutes on 2 cores)."""

from __future__ import annotations

from dataclasses import dataclass

from sgpose_cli.steps.config import rule_problems

LAYOUTS = ("tabletop", "sphere", "split")


@dataclass
class GenerateConfig:
    """Defaults of `sgpose render-occluded`."""

    n: int = 200
    """Images to render (with --layout split: at most this many of the split's images)."""
    layout: str = "tabletop"
    """tabletop (objects on a plane, occluding each other), sphere (one object per image) or
    split (poses and cameras of an existing BOP split)."""
    split: str = "train_pbr"
    """Name of the split written in the workspace."""
    chunk_size: int = 1000
    """Images per chunk folder (BlenderProc writes 1000)."""
    image_format: str = "jpg"
    """rgb/ files: jpg (as BlenderProc's train_pbr) or png."""
    jpg_quality: int = 95
    """JPEG quality."""
    distractors: int = 1
    """Procedural occluder shapes per tabletop image (not annotated)."""
    front_occluders: int = 0
    """More procedural occluders per tabletop image, each just in front of a random annotated
    object as the camera sees it (LM-O's test objects are mostly partly hidden: 58 % below
    0.9 visible, against 12 % of the tabletop instances without these)."""
    viewpoints: str = "views"
    """Tabletop: views (the camera's elevation and each object's azimuth from one of that
    object's own views, moved by view_jitter_deg: the renders show the sides the views saw,
    where the object Gaussian was fitted) or all (each object at any yaw, the camera at any
    elevation of the views' range). On LM-O, whose views and test images see each object
    from one side, views took the lite network from ADD(S)-0.1d 0.087 to 0.147 and MSPD from
    0.535 to 0.678 (docs/pose.md)."""
    view_jitter_deg: float = 10.0
    """With viewpoints = views: the standard deviation of the move from a view (degrees)."""
    front_prob: float = 1.0
    """Share of tabletop images that get the front_occluders (the others none): with 3 at
    0.25, 79 % of the LM-O objects' instances are at least 0.9 visible (docs/generate.md)."""
    light_jitter: float = 0.2
    """Brightness and colour gain per instance: 1 +- this, tinted."""
    noise_sigma: float = 0.0
    """Image noise (8-bit levels); augmentation belongs to training, so off."""
    view_bg_ratio: float = 0.5
    """With `--backgrounds views`: the share of images whose background is a crop of a
    reconstruction view around its objects (the others procedural)."""
    shadow_prob: float = 0.0
    """Share of tabletop images with a cast shadow and contact shade on the background
    (`generate/shadows.py`); 0: no LM-O ablation found a gain (docs/pose.md)."""
    shadow_strength: float = 0.6
    """Largest darkening of the background under a cast shadow, in [0, 1)."""
    supersample: int = 2
    """Render px per image px, area-averaged (`generate/supersample.py`): at 1 the rasterizer's
    low-pass widens each object by about a pixel on each side (5-7 % on the LM-O ape and cat)."""
    depth_scale: float = 0.1
    """depth/ PNGs hold depth in mm / depth_scale (0.1: 0.1 mm steps up to 6.5 m)."""
    seed: int = 0
    """Seed of layouts, backgrounds and jitter (each chunk and image has its own stream)."""

    def problems(self) -> list[tuple[str, str]]:
        """(key, message) for values the generator cannot use."""
        rules = [("n", self.n >= 1, "at least 1"),
                 ("layout", self.layout in LAYOUTS, " or ".join(LAYOUTS)),
                 ("chunk_size", self.chunk_size >= 1, "at least 1"),
                 ("image_format", self.image_format in ("jpg", "png"), "jpg or png"),
                 ("jpg_quality", 1 <= self.jpg_quality <= 100, "1 to 100"),
                 ("distractors", self.distractors >= 0, ">= 0"),
                 ("front_occluders", self.front_occluders >= 0, ">= 0"),
                 ("viewpoints", self.viewpoints in ("all", "views"), "all or views"),
                 ("view_jitter_deg", 0 <= self.view_jitter_deg <= 90, "in [0, 90]"),
                 ("front_prob", 0 <= self.front_prob <= 1, "in [0, 1]"),
                 ("light_jitter", 0 <= self.light_jitter < 1, "in [0, 1)"),
                 ("noise_sigma", self.noise_sigma >= 0, ">= 0"),
                 ("shadow_prob", 0 <= self.shadow_prob <= 1, "in [0, 1]"),
                 ("view_bg_ratio", 0 <= self.view_bg_ratio <= 1, "in [0, 1]"),
                 ("shadow_strength", 0 <= self.shadow_strength < 1, "in [0, 1)"),
                 ("supersample", 1 <= self.supersample <= 4, "1 to 4"),
                 ("depth_scale", self.depth_scale > 0, "> 0")]
        return rule_problems(self, rules)
