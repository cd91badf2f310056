"""Cast shadows and contact darkening of tabletop images, in the compositing pass: the
background behind the objects darkened under a soft, shifted copy of the scene's coverage (a
light above and to one side) and along the objects' outline (ambient occlusion where they
stand). Only the background share of each pixel is darkened, by a factor in (0, 1]: the
objects' own colours, the masks, depth and XYZ are unchanged. Each image's shadow is drawn
from its own stream, so turning shadows on changes no other draw of the image."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Shadow:
    """One image's shadow: offset (px), blur (px) and darkening of the cast shadow, blur and
    darkening of the contact shade."""

    dx: float
    dy: float
    sigma: float
    strength: float
    contact_sigma: float
    contact_strength: float


def draw_shadow(rng: np.random.Generator, height: int, prob: float, strength: float
                ) -> Shadow | None:
    """A random shadow with probability prob (None otherwise): a light direction in the
    image plane, an offset of 2-8 % of the image height, a blur of 1-3 %, a darkening of up to
    `strength` and a contact shade of half that."""
    if prob <= 0 or rng.random() >= prob:
        return None
    a = rng.uniform(0, 2 * np.pi)
    r = rng.uniform(0.02, 0.08) * height
    s = rng.uniform(0.3, 1.0) * strength
    return Shadow(float(r * np.cos(a)), float(r * np.sin(a)),
                  float(rng.uniform(0.01, 0.03) * height), float(s),
                  float(rng.uniform(0.003, 0.008) * height), float(0.5 * s))


def shade(alpha: np.ndarray, sh: Shadow) -> np.ndarray:
    """(H,W) float32 factor in (0, 1] on the background of a render whose coverage is alpha
    (H,W in [0, 1]): 1 - strength x the blurred, shifted coverage, times 1 - the contact
    strength x the coverage blurred in place."""
    import cv2

    h, w = alpha.shape
    a = np.ascontiguousarray(alpha, np.float32)
    moved = cv2.warpAffine(a, np.float32([[1, 0, sh.dx], [0, 1, sh.dy]]), (w, h),
                           flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    cast = cv2.GaussianBlur(moved, (0, 0), sh.sigma)
    contact = cv2.GaussianBlur(a, (0, 0), sh.contact_sigma)
    f = (1.0 - sh.strength * np.clip(cast, 0, 1)) * (1.0 - sh.contact_strength *
                                                     np.clip(contact, 0, 1))
    return np.clip(f, 0.0, 1.0).astype(np.float32)
