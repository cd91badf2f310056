"""Image windows and zoomed crops, and the intrinsics of the image they make.

The one pixel convention of the package (OpenCV's, bop_toolkit's): the centre of pixel (column
i, row j) is at the coordinates (i, j), so an image of width W covers [-0.5, W - 0.5]. A warp of
an image is an affine map A (2,3) of those coordinates, x' = A [x, y, 1]; the camera that sees
the warped image is K' = [A; 0 0 1] K (`warp_K`). Every crop, window and resize of the package
is one such A:

- a window of the same image starting at the integer pixel (x0, y0): A = [[1, 0, -x0],
  [0, 1, -y0]], whose K' (`window_K`) is an exact shift of the principal point;
- `crop_matrix(centre, scale, out)`: the ROI square [centre +- scale / 2] zoomed onto out x out
  pixels, sampled by `cv2.warpAffine` with A itself (GDRNPP `get_affine_transform`, no rotation);
  it maps the ROI centre to out / 2;
- `resize_matrix(x0, y0, s)`: a window at (x0, y0) resized by s with `cv2.resize`, which samples
  at half-pixel centres: x' = s (x - x0 + 0.5) - 0.5.

So rendering with `warp_K(K, A)` gives the image that warping a full render with A gives (up to
the warp's interpolation), and a ROI render aligns with a ROI crop to the pixel.
"""

from __future__ import annotations

import numpy as np


def warp_K(K: np.ndarray, A: np.ndarray) -> np.ndarray:
    """(3,3) intrinsics of the image warped by the affine map A (2,3) of pixel coordinates."""
    return np.vstack([np.asarray(A, np.float64), [0.0, 0.0, 1.0]]) @ np.asarray(K, np.float64)


def window_K(K, x0: float, y0: float):
    """Intrinsics of a window starting at pixel (x0, y0): cx - x0, cy - y0 (an exact shift, so
    it keeps K's type, numpy array or torch tensor, and dtype)."""
    Kw = K.clone() if hasattr(K, "clone") else np.array(K, copy=True)
    Kw[0, 2] -= x0
    Kw[1, 2] -= y0
    return Kw


def upsample_K(K, f: int):
    """Intrinsics of the same view at f x the resolution, pixel centres kept (integer centres:
    pixel u covers [u - 0.5, u + 0.5], so u_f = f u + (f - 1) / 2); a torch K stays torch."""
    A = np.array([[f, 0.0, 0.5 * (f - 1)], [0.0, f, 0.5 * (f - 1)]])
    if hasattr(K, "clone"):
        import torch
        return torch.as_tensor(np.vstack([A, [0, 0, 1.0]]), dtype=K.dtype) @ K
    return warp_K(K, A)


def block_mean(a: np.ndarray, f: int) -> np.ndarray:
    """Mean over f x f pixel blocks of an (f H, f W, ...) map: (H, W, ...) in a's float dtype
    (a sum of f^2 strided views: numpy's mean over a reshaped block axis is several times
    slower). What a render at `upsample_K(K, f)` shows at K's pixels."""
    dt = a.dtype if np.issubdtype(a.dtype, np.floating) else np.float64
    out = np.zeros((a.shape[0] // f, a.shape[1] // f) + a.shape[2:], dt)
    for dy in range(f):
        for dx in range(f):
            out += a[dy::f, dx::f]
    out *= 1.0 / (f * f)
    return out


def crop_matrix(center: np.ndarray, scale: float, out_size: int) -> np.ndarray:
    """(2,3) affine map from the image square [centre +- scale/2] to an out_size crop (the
    CenterNet-style `get_affine_transform` of GDRNPP, no rotation)."""
    s = out_size / scale
    return np.array([[s, 0.0, out_size / 2 - s * center[0]],
                     [0.0, s, out_size / 2 - s * center[1]]])


def roi_K(K: np.ndarray, center: np.ndarray, scale: float, out_size: int) -> np.ndarray:
    """(3,3) intrinsics of the out_size ROI that `crop` cuts at (centre, scale) px."""
    return warp_K(K, crop_matrix(center, scale, out_size))


def resize_matrix(x0: int, y0: int, s: float) -> np.ndarray:
    """(2,3) the map of a window at (x0, y0) resized by s with cv2.resize (half-pixel centres)."""
    return np.array([[s, 0.0, s * (0.5 - x0) - 0.5], [0.0, s, s * (0.5 - y0) - 0.5]])


def roi_window(center: np.ndarray, scale: float, width: int, height: int
               ) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1), end exclusive: the part of a width x height image that `crop` at
    (centre, scale) reads (the square with 2 px to spare for bilinear taps), clipped to the
    image and never empty. `crop(a[y0:y1, x0:x1], center - (x0, y0), ...)` equals
    `crop(a, center, ...)`, so a loader decodes, converts and pastes only that part."""
    half = 0.5 * scale
    x0 = int(np.clip(np.floor(center[0] - half) - 2, 0, width - 1))
    y0 = int(np.clip(np.floor(center[1] - half) - 2, 0, height - 1))
    x1 = int(np.clip(np.ceil(center[0] + half) + 3, x0 + 1, width))
    y1 = int(np.clip(np.ceil(center[1] + half) + 3, y0 + 1, height))
    return x0, y0, x1, y1


def crop(img: np.ndarray, center: np.ndarray, scale: float, out_size: int,
         nearest: bool = False) -> np.ndarray:
    """The out_size ROI of an image, mask or XYZ map at (centre, scale) px, zero outside the
    image (INTER_NEAREST for masks and XYZ, bilinear otherwise)."""
    import cv2

    M = crop_matrix(center, scale, out_size)
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(img, M, (out_size, out_size), flags=flags,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
