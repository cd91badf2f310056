"""Procedural distractor shapes made of surfels: unannotated occluders of the tabletop scenes."""

from __future__ import annotations

import numpy as np
import torch

from sgpose_cli.geometry.rotations import quats_facing
from sgpose_cli.splat.object_gaussian import ObjectGaussian
from sgpose_cli.splat.sh import rgb_to_sh0


def distractor(rng: np.random.Generator, size: float, n: int = 600) -> ObjectGaussian:
    """A procedural occluder of surfels: a box, a cylinder or a sphere about `size` m across,
    one random colour with noise, opaque flat surfels on its surface (not annotated)."""
    kind = rng.integers(3)
    u = rng.uniform(-1, 1, (n, 3))
    if kind == 0:                                   # box: push each point to a face
        ext = rng.uniform(0.3, 1.0, 3) * size / 2
        a = rng.integers(3, size=n)
        u[np.arange(n), a] = np.sign(u[np.arange(n), a])
        pts, nrm = u * ext, np.eye(3)[a] * np.sign(u[np.arange(n), a])[:, None]
    elif kind == 1:                                 # cylinder side about z
        r, h = rng.uniform(0.2, 0.5) * size, rng.uniform(0.5, 1.0) * size / 2
        ang = rng.uniform(0, 2 * np.pi, n)
        nrm = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], 1)
        pts = nrm * r + np.stack([np.zeros(n), np.zeros(n), u[:, 2] * h], 1)
    else:                                           # sphere
        nrm = u / np.linalg.norm(u, axis=1, keepdims=True)
        pts = nrm * rng.uniform(0.25, 0.5) * size
    quats = quats_facing(nrm)
    area = 4.0 * (size / 2) ** 2 * 6 / n
    sigma = np.full((n, 2), 0.6 * np.sqrt(area))
    rgb = np.clip(rng.uniform(0.1, 0.9, 3) + rng.normal(0, 0.04, (n, 3)), 0, 1)
    sh = rgb_to_sh0(torch.as_tensor(rgb)).numpy()[:, None]
    return ObjectGaussian(-1, pts, quats, sigma, np.full(n, 0.95), sh)
