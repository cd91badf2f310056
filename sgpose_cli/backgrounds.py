"""Backgrounds behind the rendered objects: procedural (smooth noise, gradients, shapes,
stripes and checkers) or crops of images from a folder. Never the real test images."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgpose_cli.errors import InvalidInputError

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


def procedural(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A random (H,W,3) uint8 background, built at half resolution and upsampled (shapes,
    patterns and noise need no more; 4x fewer pixels to draw)."""
    import cv2

    w, h = max(8, width // 2), max(8, height // 2)
    low = rng.uniform(20, 235, size=(int(rng.integers(2, 9)), int(rng.integers(2, 9)), 3))
    img = cv2.resize(low.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if rng.random() < 0.5:                                   # a linear gradient
        a = rng.uniform(0, 2 * np.pi)
        g = (np.cos(a) * xx + np.sin(a) * yy) / max(w, h)
        img += (g[..., None] * rng.uniform(-80, 80, 3)).astype(np.float32)
    for _ in range(int(rng.integers(3, 12))):               # rectangles and ellipses
        c = tuple(float(v) for v in rng.uniform(0, 255, 3))
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        bw, bh = int(rng.integers(5, max(6, w // 2))), int(rng.integers(5, max(6, h // 2)))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x0, y0), (x0 + bw, y0 + bh), c, -1)
        else:
            cv2.ellipse(img, (x0, y0), (bw // 2, bh // 2), float(rng.uniform(0, 180)), 0, 360,
                        c, -1)
    if rng.random() < 0.4:                                   # stripes or a checker
        p = float(rng.uniform(3, 20))
        pat = (np.sin(xx / p * np.pi) > 0) ^ ((np.sin(yy / p * np.pi) > 0) & (rng.random() < .5))
        img = np.where(pat[..., None], img, img * rng.uniform(0.5, 0.9))
    img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(rng.uniform(2, 10))
    img = np.clip(img, 0, 255).astype(np.uint8)
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_LINEAR)


def list_images(folder: Path) -> list[Path]:
    """Every image file under a folder (exit 3 when there is none)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InvalidInputError(folder, "the --backgrounds folder is missing")
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_EXTS)
    if not files:
        raise InvalidInputError(folder, f"the --backgrounds folder holds no image "
                                        f"({', '.join(IMAGE_EXTS)})")
    return files


def from_folder(files: list[Path], rng: np.random.Generator, width: int, height: int
                ) -> np.ndarray:
    """A random crop of a random image, resized to (H,W,3) uint8."""
    import cv2

    from sgpose_cli.bop.io import read_image

    img = read_image(files[int(rng.integers(len(files)))])
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, -1)
    h, w = img.shape[:2]
    s = rng.uniform(0.5, 1.0)
    ch, cw = max(8, int(h * s)), max(8, int(min(w, h * s * width / height)))
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, max(1, w - cw + 1)))
    return cv2.resize(img[y0:y0 + ch, x0:x0 + cw], (width, height),
                      interpolation=cv2.INTER_AREA)
