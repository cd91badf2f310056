"""`rasterize_surfels`: render 2D Gaussian surfels into every map SGPose needs.

Functional, in the style of gsplat's `rasterization`: tensors in, a dict of maps out, no state.
Two interchangeable compositing back ends compute the same maps:
- "torch": the pure-PyTorch pair list of `reference.py` (autograd; also runs on CUDA tensors);
- "numba": compiled CPU kernels with a hand-written backward (`fast.py`), for CPU tensors.
"auto" takes numba for CPU tensors and torch otherwise.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from sgpose_cli.geometry.roi import window_K
from sgpose_cli.splat.constants import FAR_N, NEAR_N
from sgpose_cli.splat.project import project


def normal_from_depth(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Camera-frame unit normals (H,W,3) of a z-depth map by central differences of the
    back-projected points (2DGS `depth_to_normal`; integer pixel centres); border pixels are 0."""
    H, W = depth.shape
    dt = depth.dtype
    ys, xs = torch.meshgrid(torch.arange(H, dtype=dt, device=depth.device),
                            torch.arange(W, dtype=dt, device=depth.device), indexing="ij")
    X = torch.stack([(xs - K[0, 2]) / K[0, 0] * depth, (ys - K[1, 2]) / K[1, 1] * depth, depth],
                    -1)
    if H < 3 or W < 3:
        return torch.zeros_like(X)
    dy = X[2:, 1:-1] - X[:-2, 1:-1]
    dx = X[1:-1, 2:] - X[1:-1, :-2]
    n = torch.linalg.cross(dy, dx, dim=-1)
    n = n / torch.linalg.norm(n, dim=-1, keepdim=True).clamp_min(1e-12)
    return F.pad(n, (0, 0, 1, 1, 1, 1))   # a zero border (cheaper than an indexed write)


def rasterize_surfels(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
                      opacities: torch.Tensor, colors: torch.Tensor, K: torch.Tensor,
                      R: torch.Tensor, t: torch.Tensor, width: int, height: int,
                      background: torch.Tensor | None = None, sh_degree: int | None = None,
                      near: float = NEAR_N, far: float = FAR_N, backend: str = "auto",
                      means2d: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Render one view of N surfels.

    Inputs (the caller's units; reconstruction uses metres): means (N,3); quats (N,4) wxyz;
    scales (N,2) > 0; opacities (N) in (0,1); colors (N,3), or SH (N,(d+1)^2,3) with
    sh_degree = d; K (3,3) OpenCV with integer pixel centres; world-to-camera R (3,3), t (3);
    background (3) (default black); near/far of culling and the distortion mapping.

    Returns (H,W[,C]) maps: rgb, alpha, depth_expected (D/A), depth_alpha (the paper's d^alpha
    = sum_i w_i * max{d_i | T_i > 0.5}: the alpha times the median depth), depth_median,
    depth_peak and peak_id (depth and index of the max-weight surfel; no gradient), normal and
    normal_world (rendered, unnormalised), normal_from_depth and normal_from_depth_world,
    distortion (2DGS: NDC-mapped, squared, prefix form), distortion_l1 (sum_{j<i} 2 w_i w_j
    (z_i - z_j) on raw depth); per surfel: radii (N), visible (N, contributes to a pixel),
    means2d (N,2; its .grad after backward is the screen-space gradient), n_pairs.
    """
    dt = means.dtype
    dev = means.device
    K = K.to(dev, dt)              # the camera follows the surfels' device (CPU or CUDA)
    R = R.to(dev, dt)
    t = t.to(dev, dt).reshape(3)
    P = project(means, quats, scales, opacities, colors, K, R, t, width, height,
                sh_degree=sh_degree, near=near, means2d=means2d)
    if backend == "auto":
        backend = "numba" if dev.type == "cpu" else "torch"
    if backend == "torch":
        from sgpose_cli.splat.reference import build_pairs, composite
        pix, gid = build_pairs(P, width, height, near)
        maps = composite(P, pix, gid, width, height, near, far)
        visible = torch.zeros(len(means), dtype=torch.bool, device=dev)
        visible[gid] = True
        n_pairs = len(gid)
    elif backend == "numba":
        from sgpose_cli.splat.fast import composite_fast
        maps = composite_fast(P, width, height, near, far)
        visible, n_pairs = maps.pop("visible"), maps.pop("n_pairs")
    else:
        raise ValueError(f"unknown rasterizer backend {backend!r}")
    bg = (torch.zeros(3, dtype=dt, device=dev) if background is None
          else background.to(dev, dt).reshape(3))
    A = maps["A"]
    rgb = maps["C"] + (1.0 - A).unsqueeze(-1) * bg
    depth_exp = torch.nan_to_num(maps["D"] / A, nan=0.0, posinf=0.0, neginf=0.0)
    depth_exp = torch.where(A > 0, depth_exp, torch.zeros_like(depth_exp))
    nfd = normal_from_depth(depth_exp, K)
    return {
        "rgb": rgb, "alpha": A, "depth_expected": depth_exp,
        "depth_alpha": A * maps["depth_median"], "depth_median": maps["depth_median"],
        "depth_peak": maps["depth_peak"], "peak_id": maps["peak_id"],
        "normal": maps["N"], "normal_world": maps["N"] @ R,
        "normal_from_depth": nfd, "normal_from_depth_world": nfd @ R,
        "distortion": maps["distortion"], "distortion_l1": maps["distortion_l1"],
        "n_contrib": maps["n_contrib"], "radii": P.radius, "visible": visible,
        "means2d": P.means2d, "n_pairs": torch.tensor(n_pairs),
    }


@torch.no_grad()
def render_full(means, quats, scales, opacities, colors, K, R, t, width: int, height: int,
                band: int = 120, **kw) -> dict[str, torch.Tensor]:
    """No-grad render of a large frame in horizontal bands of `band` rows (bounded memory).

    Each band is a window of the same camera (`geometry.roi.window_K`), so the maps equal one
    full render.
    """
    K = torch.as_tensor(K)
    parts = []
    for y0 in range(0, height, band):
        h = min(band, height - y0)
        Kb = window_K(K.to(means.dtype), 0, y0)
        parts.append(rasterize_surfels(means, quats, scales, opacities, colors, Kb, R, t, width,
                                       h, **kw))
    out = {}
    for k in parts[0]:
        if parts[0][k].dim() >= 2 and parts[0][k].shape[:2] == (min(band, height), width):
            out[k] = torch.cat([p[k] for p in parts], 0)
    out["normal_from_depth"] = normal_from_depth(out["depth_expected"], torch.as_tensor(K)
                                                 .to(means.dtype))
    out["normal_from_depth_world"] = out["normal_from_depth"] @ torch.as_tensor(R).to(means.dtype)
    out["radii"] = torch.stack([p["radii"] for p in parts]).max(0).values
    out["visible"] = torch.stack([p["visible"] for p in parts]).any(0)
    return out
