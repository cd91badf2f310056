"""Scaling on one machine, all in one run: render-occluded unsharded (the baseline), with
`--workers 2`, and as 2 shards one after the other (outputs compared byte for byte, wall
times); train-pose under torchrun with 2 ranks (gloo, CPU) against 1 (same losses, seconds
per iteration). Prints what each stage uses of this machine (numba / torch threads, cores).

Objects: short reconstructions of the example dataset's two objects, made first.
Run: .venv/bin/python benchmarks/bench_scale.py [--images 48] [--chunk 6] [--iterations 40]
     [--preset lite] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import REPO


def sg(ws: Path, *args: str, env: dict | None = None) -> float:
    """Run `sgpose -q -w WS ARGS`; its wall seconds."""
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "sgpose_cli", "-q", "-w", str(ws), *args],
                       capture_output=True, text=True, cwd=REPO, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    return time.perf_counter() - t0


def outputs(ws: Path) -> dict:
    return {p.relative_to(ws): p.read_bytes() for d in ("train_pbr", "xyz_crop")
            for p in (ws / d).rglob("*") if p.is_file()}


def base_workspace() -> Path:
    ws = Path(tempfile.mkdtemp(prefix="bench_scale_")) / "base"
    sg(ws, "make-example", "--n", "30")
    sg(ws, "select-views", "--dataset", str(ws / "example"), "--obj", "1,2", "--n", "10",
       "--min-visib", "0.6")
    sg(ws, "reconstruct", "--obj", "1,2", "--iterations", "600", "--resolution", "96")
    return ws


def fresh(base: Path, name: str) -> Path:
    ws = base.parent / name
    shutil.copytree(base, ws, ignore=shutil.ignore_patterns("train_pbr", "xyz_crop", "bop"))
    return ws


def bench_render(base: Path, images: int, chunk: int, workers: int) -> list[tuple]:
    args = ["render-occluded", "--obj", "1,2", "--n", str(images), "--chunk-size", str(chunk)]
    rows, ref = [], None
    for label in ("unsharded", f"--workers {workers}", f"{workers} shards in turn"):
        ws = fresh(base, label.replace(" ", "_").replace("-", ""))
        if label == "unsharded":
            t = sg(ws, *args)
        elif label.startswith("--workers"):
            t = sg(ws, *args, "--workers", str(workers))
        else:
            t = sum(sg(ws, *args, "--shard", f"{k}/{workers}") for k in range(workers))
        out = outputs(ws)
        ref = out if ref is None else ref
        rows.append((label, t, images / t, out == ref, len(out)))
    return rows


def torchrun(ws: Path, ranks: int, preset: str, iterations: int) -> tuple[float, list]:
    env = {**os.environ, "OMP_NUM_THREADS": str(max(1, (os.cpu_count() or 2) // ranks))}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
           f"--nproc_per_node={ranks}", "-m", "sgpose_cli", "-q", "-w", str(ws), "train-pose",
           "--dataset", str(ws / "bop/example"), "--preset", preset, "--iterations",
           str(iterations), "--device", "cpu", "--force"]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    log = json.loads((ws / "pose/example/log.json").read_text())["train"]
    return log[-1]["time_s"] / len(log), log


def bench_ddp(base: Path, preset: str, iterations: int) -> list[tuple]:
    ws = base.parent / "ddp"
    shutil.copytree(base, ws)
    sg(ws, "render-occluded", "--obj", "1,2", "--n", "48", "--chunk-size", "12")
    sg(ws, "export-bop", "--include-real")
    rows, ref = [], None
    for ranks in (1, 2):
        s_it, log = torchrun(ws, ranks, preset, iterations)
        ref = log if ref is None else ref
        dl = max(abs(a["loss"] - b["loss"]) / abs(a["loss"]) for a, b in zip(ref, log))
        rows.append((ranks, s_it, dl))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--images", type=int, default=48)
    ap.add_argument("--chunk", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--preset", default="lite")
    ap.add_argument("--iterations", type=int, default=40)
    a = ap.parse_args()
    import numba
    import torch
    print(f"machine: {os.cpu_count()} cores; numba {numba.config.NUMBA_NUM_THREADS} threads; "
          f"torch {torch.get_num_threads()} threads; torch {torch.__version__}")
    base = base_workspace()
    rows = bench_render(base, a.images, a.chunk, a.workers)
    t0 = rows[0][1]
    print(f"\nrender-occluded, {a.images} images in chunks of {a.chunk} (2 objects):")
    print("| run | wall s | images/s | vs unsharded | outputs identical |")
    print("|---|---|---|---|---|")
    for label, t, ips, same, n in rows:
        print(f"| {label} | {t:.1f} | {ips:.2f} | {t0 / t:.2f}x | {same} ({n} files) |")
    rows = bench_ddp(base, a.preset, a.iterations)
    print(f"\ntrain-pose {a.preset}, {a.iterations} iterations, torchrun gloo on the CPU "
          f"(global batch fixed):")
    print("| ranks | s / iteration | vs 1 rank | max relative loss difference |")
    print("|---|---|---|---|")
    for ranks, s_it, dl in rows:
        print(f"| {ranks} | {s_it:.3f} | {rows[0][1] / s_it:.2f}x | {dl:.1e} |")
    shutil.rmtree(base.parent, ignore_errors=True)


if __name__ == "__main__":
    main()
