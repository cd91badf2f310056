"""Surfel rasterizer: forward+backward ms, kept pairs per second and peak memory, for the
PyTorch pair-list reference and the compiled (numba) path, in the same run, on 2 threads; the
last column is the numba path with fresh work buffers on every call (no pool, fast._buffer).

Scene (as in docs/rasterizer.md): surfels on a bumpy unit
sphere seen from 3.5 units with f = 1.4 W; "surface" = tangent surfels of 2-6 px 3-sigma radius,
opacity 0.5-1; "init" = random positions in the unit ball, random orientations, ~15 px, opacity
0.1 (2DGS's initial opacity). Loss: L1(rgb) + 100 distortion + 0.05 (1 - normal . normal from
depth), float32. Each (case, implementation) runs in its own process so the peak RSS is its own.
Run: .venv/bin/python benchmarks/bench_rasterizer.py [--quick]
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

from _common import REPO, peak_rss_mib

CASES = [(128, 4096, "surface"), (128, 20000, "surface"), (256, 4096, "surface"),
         (256, 20000, "surface"), (128, 4096, "init"), (256, 4096, "init"),
         (128, 20000, "init"), (256, 20000, "init"), (384, 20000, "surface")]


def scene(W: int, n: int, kind: str, seed: int = 0):
    import torch
    g = torch.Generator().manual_seed(seed)
    px_per_unit = 1.4 * W / 3.5
    if kind == "surface":
        d = torch.randn(n, 3, generator=g)
        d = d / d.norm(dim=1, keepdim=True)
        r = 1.0 + 0.05 * torch.sin(6 * d[:, 0]) * torch.cos(5 * d[:, 1])
        means = d * r[:, None]
        # quaternion rotating +z onto the radial direction
        z = torch.tensor([0.0, 0.0, 1.0])
        axis = torch.linalg.cross(z.expand_as(d), d, dim=-1)
        s = axis.norm(dim=1, keepdim=True).clamp_min(1e-9)
        ang = torch.acos(d[:, 2].clamp(-1, 1))
        quats = torch.cat([torch.cos(ang / 2)[:, None], torch.sin(ang / 2)[:, None] * axis / s], 1)
        rad_px = 2 + 4 * torch.rand(n, 2, generator=g)
        opac = 0.5 + 0.5 * torch.rand(n, generator=g)
    else:
        means = torch.randn(n, 3, generator=g)
        means = means / means.norm(dim=1, keepdim=True) * torch.rand(n, 1, generator=g) ** (1 / 3)
        quats = torch.randn(n, 4, generator=g)
        rad_px = torch.full((n, 2), 15.0) * (0.8 + 0.4 * torch.rand(n, 2, generator=g))
        opac = torch.full((n,), 0.1)
    scales = rad_px / (3 * px_per_unit)
    rgb = torch.rand(n, 3, generator=g)
    K = torch.tensor([[1.4 * W, 0, (W - 1) / 2], [0, 1.4 * W, (W - 1) / 2], [0, 0, 1]])
    R = torch.eye(3)
    t = torch.tensor([0.0, 0.0, 3.5])
    return means, quats, scales, opac, rgb, K, R, t, W, W


def run_one(W: int, n: int, kind: str, impl: str, quick: bool) -> dict:
    import torch
    torch.set_num_threads(2)
    from sgpose_cli.splat.rasterize import rasterize_surfels
    if impl == "numba-fresh":   # what the pool saves: a new array for every work buffer
        import numpy as np
        from sgpose_cli.splat import fast
        fast._buffer = lambda key, n, dtype: np.empty(n, dtype)   # noqa: ARG005
        impl = "numba"
    means, quats, scales, opac, rgb, K, R, t, W_, H = scene(W, n, kind)
    params = [x.clone().requires_grad_(True) for x in (means, quats, scales, opac, rgb)]
    target = torch.rand(H, W_, 3, generator=torch.Generator().manual_seed(1))

    def step():
        for p in params:
            p.grad = None
        out = rasterize_surfels(*params, K, R, t, W_, H, backend=impl)
        nrm = (out["normal_world"] * out["normal_from_depth_world"]).sum(-1)
        loss = ((out["rgb"] - target).abs().mean() + 100 * out["distortion"].mean()
                + 0.05 * (out["alpha"].detach() - nrm).mean())
        loss.backward()
        return int(out["n_pairs"])

    big = n * (15 if kind == "init" else 4) ** 2 > 2e6
    warm, rep = (1, 3) if (big or quick) else (2, 7)
    for _ in range(warm):
        pairs = step()
    ts = []
    for _ in range(rep):
        t0 = time.perf_counter()
        pairs = step()
        ts.append(time.perf_counter() - t0)
    ts.sort()
    sec = ts[len(ts) // 2]
    return {"ms": 1e3 * sec, "pairs": pairs, "mpairs_s": pairs / sec / 1e6, "rss": peak_rss_mib()}


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--one":
        W, n, kind, impl, quick = sys.argv[2:7]
        print(json.dumps(run_one(int(W), int(n), kind, impl, quick == "1")))
        return
    quick = "--quick" in sys.argv
    cases = CASES[:2] if quick else CASES
    print("2DGS rasterizer, forward+backward incl. loss, float32, 2 threads "
          "(median; init cases with 20k surfels: 3 repeats)")
    print(f"{'image':>6}{'surfels':>8}{'kind':>9}{'kept pairs':>12} | {'torch ms':>9}"
          f"{'Mpair/s':>8}{'RSS MiB':>8} | {'numba ms':>9}{'Mpair/s':>8}{'RSS MiB':>8}"
          f"{'speed-up':>9} | {'fresh ms':>9}")
    for W, n, kind in cases:
        res = {}
        for impl in ("torch", "numba", "numba-fresh"):
            p = subprocess.run([sys.executable, __file__, "--one", str(W), str(n), kind, impl,
                                "1" if quick else "0"], capture_output=True, text=True,
                               cwd=REPO / "benchmarks")
            if p.returncode != 0:
                print(p.stderr[-2000:])
                raise SystemExit(1)
            res[impl] = json.loads(p.stdout.strip().splitlines()[-1])
        a, b, c = res["torch"], res["numba"], res["numba-fresh"]
        print(f"{W:>5}²{n:>8}{kind:>9}{b['pairs']:>12,} | {a['ms']:>9.1f}{a['mpairs_s']:>8.2f}"
              f"{a['rss']:>8.0f} | {b['ms']:>9.1f}{b['mpairs_s']:>8.2f}{b['rss']:>8.0f}"
              f"{a['ms'] / b['ms']:>8.2f}x | {c['ms']:>9.1f}")


if __name__ == "__main__":
    main()
