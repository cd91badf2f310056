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


SOURCES_FILE = "background_sources.json"
"""In a scene folder rendered with real-view backgrounds: the images they were cut from."""


def write_sources(scene_dir: Path, keys: set[tuple[int, int]]) -> None:
    """Write scene_dir/SOURCES_FILE: {"images": [{scene_id, im_id}, ...]} (sorted)."""
    import json

    from sgpose_cli.steps.atomic import atomic_write_text
    atomic_write_text(Path(scene_dir) / SOURCES_FILE, json.dumps(
        {"images": [{"scene_id": sc, "im_id": im} for sc, im in sorted(keys)]}))


def read_sources(split_dir: Path) -> set[tuple[int, int]]:
    """(scene_id, im_id) of every SOURCES_FILE in a split's scene folders (exit 3 naming a
    malformed one)."""
    from sgpose_cli.bop.io import load_json

    out = set()
    for p in sorted(Path(split_dir).glob(f"*/{SOURCES_FILE}")):
        doc = load_json(p)
        try:
            out |= {(int(e["scene_id"]), int(e["im_id"])) for e in doc["images"]}
        except (KeyError, TypeError, ValueError):
            raise InvalidInputError(p, "expected {images: [{scene_id, im_id}, ...]}") from None
    return out


def summed_area(mask: np.ndarray) -> np.ndarray:
    """(H+1,W+1) int64 summed-area table of a boolean mask (any rectangle's count in O(1))."""
    sat = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), np.int64)
    sat[1:, 1:] = np.cumsum(np.cumsum(mask, 0, dtype=np.int64), 1)
    return sat


def box_mask(shape: tuple[int, int], boxes: list, margin: float = 0.05, pad: int = 4
             ) -> np.ndarray:
    """(H,W) bool: every xywh box grown by margin x its size + pad px on each side."""
    m = np.zeros(shape, bool)
    h, w = shape
    for x, y, bw, bh in boxes:
        if bw <= 0 or bh <= 0:
            continue
        gx, gy = margin * bw + pad, margin * bh + pad
        x0, y0 = max(0, int(np.floor(x - gx))), max(0, int(np.floor(y - gy)))
        x1, y1 = min(w, int(np.ceil(x + bw + gx))), min(h, int(np.ceil(y + bh + gy)))
        m[y0:y1, x0:x1] = True
    return m


def free_rect(sat: np.ndarray, rng: np.random.Generator, aspect: float, min_frac: float = 0.3,
              tries: int = 40) -> tuple[int, int, int, int] | None:
    """A random (x0, y0, x1, y1) rectangle of width / height = aspect, 30-100 % of the image
    height (shrinking with each failed try), holding no pixel of sat's mask; None when none of
    `tries` draws is clear."""
    h, w = sat.shape[0] - 1, sat.shape[1] - 1
    for t in range(tries):
        ch = int(rng.uniform(min_frac, 1.0) * h * 0.93 ** t)
        cw = int(ch * aspect)
        if cw > w:
            cw, ch = w, int(w / aspect)
        if ch < 8 or cw < 8:
            return None
        x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
        x1, y1 = x0 + cw, y0 + ch
        if sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0] == 0:
            return x0, y0, x1, y1
    return None


class RealBackgrounds:
    """Backgrounds cut from real images around what they show of the annotated objects:
    random crops (and mirror images) that hold no pixel of any annotated instance's visible
    box (grown by `box_mask`'s margin), so no unlabelled copy of a target enters a training
    image. Images are decoded once and kept (a few dozen reconstruction views)."""

    def __init__(self, images: list[tuple[Path, list, tuple]]):
        """images: (rgb path, xywh boxes of every annotated instance, a key naming it)."""
        self.images = images
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _load(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        if i not in self._cache:
            from sgpose_cli.bop.io import read_image
            img = read_image(self.images[i][0])
            if img.ndim == 2:
                img = np.repeat(img[..., None], 3, -1)
            self._cache[i] = (img, summed_area(box_mask(img.shape[:2], self.images[i][1])))
        return self._cache[i]

    def draw_rect(self, rng: np.random.Generator, aspect: float
                  ) -> tuple[int, tuple[int, int, int, int]] | None:
        """(image index, clear (x0, y0, x1, y1) rectangle of that aspect), or None when the
        drawn image has none."""
        i = int(rng.integers(len(self.images)))
        r = free_rect(self._load(i)[1], rng, aspect)
        return None if r is None else (i, r)

    def draw(self, rng: np.random.Generator, width: int, height: int
             ) -> tuple[np.ndarray, tuple] | None:
        """(an (H,W,3) uint8 crop, the key of its image), or None when the drawn image has no
        clear crop of that shape."""
        import cv2

        got = self.draw_rect(rng, width / height)
        if got is None:
            return None
        i, (x0, y0, x1, y1) = got
        crop = self._load(i)[0][y0:y1, x0:x1]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        return (cv2.resize(np.ascontiguousarray(crop), (width, height),
                           interpolation=cv2.INTER_AREA), self.images[i][2])
