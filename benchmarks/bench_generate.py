"""Synthetic data generation: tabletop scenes per second end to end (layout, background, render,
masks, XYZ, encode + write as render-occluded runs them), for the numba forward-only pass and
the PyTorch reference path, shadows on every image, backgrounds cut from the views and 3
front occluders on every image (each against the first row), supersampled renders
(`--supersample 1,2`: each factor against the first), with the GT mesh z-buffer renderer on
the same scenes (joint + per-instance masks, what `sgpose masks` does) as a second baseline,
all in one run.

Objects: the reconstructions of a workspace (`--workspace WS --obj ape,can,...`, e.g. the LM-O
workspace of bench_reconstruct.py); without one, short reconstructions of the example dataset's
two objects are made first. Prints per-stage ms, surfels and pairs per scene, peak RSS.
Run: .venv/bin/python benchmarks/bench_generate.py [--workspace WS --obj ape,can,cat,driller,eggbox]
     [--scenes 40] [--gt-models DIR]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _common import REPO, peak_rss_mib

from sgpose_cli.generate.compose import render_frame
from sgpose_cli.generate.config import GenerateConfig
from sgpose_cli.generate.writer import write_tables
from sgpose_cli.pipeline.render_occluded import STAGES, SceneSource, chunk_files, render_images
from sgpose_cli.splat.object_gaussian import load_object


def sg(ws: Path, *args: str) -> None:
    p = subprocess.run([sys.executable, "-m", "sgpose_cli.cli.main", "-q", "-w", str(ws), *args],
                       capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 0, p.stderr


def example_workspace() -> tuple[Path, list[int], Path]:
    ws = Path(tempfile.mkdtemp(prefix="bench_gen_"))
    sg(ws, "make-example", "--n", "30")
    sg(ws, "select-views", "--dataset", str(ws / "example"), "--obj", "1,2", "--n", "10",
       "--min-visib", "0.6")
    sg(ws, "reconstruct", "--obj", "1,2", "--iterations", "600", "--resolution", "96")
    return ws, [1, 2], ws / "example" / "models"


def scenes(ws: Path, ids: list[int], distractors: int, supersample: int = 1):
    """The objects and render-occluded's tabletop SceneSource over them."""
    objects = {o: load_object(ws, o) for o in ids}
    cfg = GenerateConfig(distractors=distractors, supersample=supersample)
    return objects, SceneSource(ws, cfg, objects, None)


def specs_of(source: SceneSource, seed: tuple[int, ...], n: int) -> list:
    """(SceneSpec, rng) of images 0..n-1 as `render_images` draws them from seed."""
    out = []
    for i in range(n):
        rng = np.random.default_rng([*seed, i])
        out.append((source(i, rng), rng))
    return out


def run_fast(source: SceneSource, seed: tuple[int, ...], n: int, out: Path) -> dict:
    """End to end as render-occluded runs a chunk (`render_images`: layout, background,
    render, masks, XYZ, then encode + write on the writer thread); per-stage seconds."""
    files = chunk_files(source.cfg, out, out / "xyz")
    t0 = time.perf_counter()
    st = render_images(source, 0, n, seed, files)
    write_tables(files)
    return {**st, "total_s": time.perf_counter() - t0, "surfels": st["surfels"] / n,
            "pairs": st["pairs"] / n}


def run_reference(objects, specs) -> float:
    """Seconds per scene of the PyTorch reference path (render only)."""
    from sgpose_cli.splat.instances import render_instances_reference
    t0 = time.perf_counter()
    for spec, rng in specs:
        render_frame(spec, objects, rng, np.zeros((spec.height, spec.width, 3), np.uint8),
                     renderer=render_instances_reference)
    return (time.perf_counter() - t0) / len(specs)


def run_meshes(models_dir: Path, specs) -> float:
    """Seconds per scene of the GT mesh z-buffer: joint and per-instance masks."""
    from sgpose_cli.bop import io
    from sgpose_cli.meshrender.gt_info import instance_gt
    models = {}
    t_total = 0.0
    for spec, _ in specs:
        ms = []
        for o, _, _ in spec.instances:
            if o not in models:
                models[o] = io.load_ply(models_dir / f"obj_{o:06d}.ply")
            ms.append(models[o])
        poses = [(R, t * 1000.0) for _, R, t in spec.instances]
        t0 = time.perf_counter()
        instance_gt(ms, poses, np.asarray(spec.K), spec.width, spec.height)
        t_total += time.perf_counter() - t0
    return t_total / len(specs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", type=Path, default=None)
    ap.add_argument("--obj", default="")
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--reference-scenes", type=int, default=2)
    ap.add_argument("--distractors", type=int, default=1)
    ap.add_argument("--gt-models", type=Path, default=None)
    ap.add_argument("--supersample", default="1,2",
                    help="render px per image px, the first the baseline of the others")
    a = ap.parse_args()
    torch.set_num_threads(2)
    if a.workspace is None:
        ws, ids, gt_models = example_workspace()
    else:
        ws, ids, gt_models = a.workspace, [int(x) for x in a.obj.split(",")], a.gt_models
    factors = [int(f) for f in a.supersample.split(",")]
    objects, source = scenes(ws, ids, a.distractors, factors[0])
    out = Path(tempfile.mkdtemp(prefix="bench_gen_out_"))
    run_fast(source, (0, 0), 1, out / "warm")            # numba compile
    n = a.scenes
    fast = run_fast(source, (0, 1), n, out / "run")
    others = {f: run_fast(scenes(ws, ids, a.distractors, f)[1], (0, 1), n, out / f"ss{f}")
              for f in factors[1:]}
    from dataclasses import replace

    from sgpose_cli.pipeline.render_occluded import view_backgrounds
    shadowed = run_fast(SceneSource(ws, replace(source.cfg, shadow_prob=1.0), objects, None),
                        (0, 1), n, out / "shadow")
    viewbg = run_fast(SceneSource(ws, replace(source.cfg, view_bg_ratio=1.0), objects, None,
                                  None, view_backgrounds(ws, ids)), (0, 1), n, out / "views")
    front = run_fast(SceneSource(ws, replace(source.cfg, front_occluders=3), objects, None),
                     (0, 1), n, out / "front")
    specs = specs_of(source, (0, 1), n)
    ref = run_reference(objects, specs[:a.reference_scenes])
    mesh = run_meshes(gt_models, specs) if gt_models is not None else None
    w, h = specs[0][0].width, specs[0][0].height
    print(f"tabletop scenes of {len(ids)} objects + {a.distractors} distractor(s), {w}x{h}, "
          f"{n} scenes; surfels per scene {fast['surfels']:.0f}, pairs {fast['pairs']:.0f}")
    print(f"{'path':<34}{'scenes/s':>10}{'ms/scene':>10}")
    print(f"{'fast, end to end (render..write)':<34}{n / fast['total_s']:>10.2f}"
          f"{1000 * fast['total_s'] / n:>10.1f}")
    for k in STAGES:
        label = k[:-2] + (" (writer thread)" if k == "write_s" else "")
        print(f"{'  ' + label + ' (ms)':<34}{'':>10}{1000 * fast[k] / n:>10.1f}")
    for f, o in others.items():
        print(f"{f'fast, supersampled {f}x':<34}{n / o['total_s']:>10.2f}"
              f"{1000 * o['total_s'] / n:>10.1f}   render x{o['render_s'] / fast['render_s']:.2f}"
              f", end to end x{o['total_s'] / fast['total_s']:.2f} of {factors[0]}x")
    again = run_fast(source, (0, 1), n, out / "again")    # the first row once more: drift
    print(f"{'fast, end to end, again':<34}{n / again['total_s']:>10.2f}"
          f"{1000 * again['total_s'] / n:>10.1f}")
    fast = min(fast, again, key=lambda o: o["total_s"])
    base = fast['background_s'] + fast['render_s']
    for label, o in (("shadows on every image", shadowed), ("view backgrounds", viewbg),
                     ("3 front occluders per image", front)):
        print(f"{label:<34}{n / o['total_s']:>10.2f}{1000 * o['total_s'] / n:>10.1f}"
              f"   background+render x{(o['background_s'] + o['render_s']) / base:.2f}"
              f", end to end x{o['total_s'] / fast['total_s']:.2f} of the faster of the two")
    print(f"{'PyTorch reference, render only':<34}{1 / ref:>10.2f}{1000 * ref:>10.1f}"
          f"   x{ref / (fast['render_s'] / n):.1f} slower than the fast render")
    if mesh is not None:
        print(f"{'GT mesh z-buffer, masks only':<34}{1 / mesh:>10.2f}{1000 * mesh:>10.1f}"
              f"   (a CAD baseline: {mesh / (fast['render_s'] / n):.2f} x the fast render)")
    print(f"50k images at this rate: {50000 * fast['total_s'] / n / 3600:.2f} h; "
          f"peak RSS {peak_rss_mib() / 1024:.2f} GiB")


if __name__ == "__main__":
    main()
