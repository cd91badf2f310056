"""`turntable.gif` of a reconstruction: a 360-degree orbit of the object Gaussian about the
vertical of the given views, at their mean elevation and distance, on white (imageio, GIF).
People judge a reconstruction by looking at it from all sides, the unseen ones included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sgpose_cli.splat.ply import SplatModel
from sgpose_cli.splat.rasterize import rasterize_surfels
from sgpose_cli.steps.atomic import atomic_write_bytes


def orbit_poses(poses: list[tuple[np.ndarray, np.ndarray]], centre: np.ndarray, frames: int
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """(R, t m) object-to-camera of `frames` cameras evenly around `centre` (m, model frame),
    from the views' poses (R, t m): up is their mean image-up direction, elevation and distance
    their means."""
    up = -np.mean([R[1] for R, _ in poses], 0)         # OpenCV y points down in the image
    up /= np.linalg.norm(up)
    rel = np.array([-R.T @ np.reshape(t, 3) - centre for R, t in poses])
    dist = float(np.linalg.norm(rel, axis=1).mean())
    elev = float(np.mean(np.arcsin(np.clip(rel @ up / np.linalg.norm(rel, axis=1), -1, 1))))
    e1 = rel[0] - (rel[0] @ up) * up
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    out = []
    for az in np.linspace(0, 2 * np.pi, frames, endpoint=False):
        pos = centre + dist * (np.cos(elev) * (np.cos(az) * e1 + np.sin(az) * e2) +
                               np.sin(elev) * up)
        z = (centre - pos) / np.linalg.norm(centre - pos)
        x = np.cross(z, up)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])           # rows: camera x (right), y (down), z
        out.append((R, -R @ pos))
    return out


def write_turntable(splat: SplatModel, poses: list[tuple[np.ndarray, np.ndarray]],
                    path: Path, size: int = 160, frames: int = 36, ms_per_frame: int = 80
                    ) -> None:
    """Render the orbit of a splat (units m) around the views' poses (R, t m), size x size px,
    the opaque surfels (opacity >= 0.5; 1-99 % of their extent, so that a few floaters do not
    shrink the object) filling ~85 % of the frame, and write it as a looping GIF,
    atomically."""
    import imageio.v3 as iio

    assert splat.units == "m", splat.units
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    surf = [f32(a) for a in (splat.means, splat.quats, splat.scales, splat.opacities, splat.sh)]
    opaque = splat.means[splat.opacities >= 0.5]
    opaque = opaque if len(opaque) else splat.means
    lo, hi = np.percentile(opaque, 1, axis=0), np.percentile(opaque, 99, axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.percentile(np.linalg.norm(opaque - centre, axis=1), 99)), 1e-6)
    imgs = []
    for R, t in orbit_poses(poses, centre, frames):
        dist = float(np.linalg.norm(R @ centre + t))
        f = 0.85 * size * dist / (2 * radius)
        K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]])
        with torch.no_grad():
            rgb = rasterize_surfels(*surf, f32(K), f32(R), f32(t), size, size,
                                    background=torch.ones(3), sh_degree=splat.sh_degree)["rgb"]
        imgs.append((np.clip(rgb.numpy(), 0, 1) * 255).astype(np.uint8))
    data = iio.imwrite("<bytes>", np.stack(imgs), extension=".gif", duration=ms_per_frame,
                       loop=0)
    atomic_write_bytes(path, data)
