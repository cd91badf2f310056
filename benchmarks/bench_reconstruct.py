"""Reconstruction on real LM-O: the 5 annotated objects from 10 views each (select-views
--min-visib 0.9, uniform) with the CPU preset, plus ablations on one object, in one run.

Each reconstruction is a `sgpose reconstruct` subprocess (its own peak RSS); masks come from
`sgpose masks --out` (a mirror of the read-only dataset). The GT meshes are read only for the
accuracy / completeness columns. Baseline bar (a plain
surfel fit on the driller measured before this project's reconstruct, 8 min): acc 0.10 / 0.55 /
0.77 at 1 / 3 / 5 mm. The last three
columns score the rendered surface (median-depth pixels of the given views, back-projected).
The simple baseline measured in the same run is the visual hull of the same 10 masks (surface of
2 mm voxels, scored like the surfel centres): what the silhouettes alone give, in seconds.
A second table splits each object's centres by whether their nearest GT surface point is seen
by a given view (recon_metrics.seen_samples): where the views constrain the geometry.
Run: .venv/bin/python benchmarks/bench_reconstruct.py [--objects ape,driller] [--ablate cat]
     [--iterations N] [--no-ablations]   (--objects "" runs only the ablations)
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import LMO, REPO

OBJS = {"ape": 1, "can": 5, "cat": 6, "driller": 8, "eggbox": 10}
# (label, CLI flags, environment overrides of sgpose.toml keys)
PAPER_WARP_AT = {"SGPOSE_RECONSTRUCT_WARP_AT": str(4999 / 30000)}
ABLATIONS = [("no warp", ["--no-warp"], {}), ("warp at 4999/30k", [], PAPER_WARP_AT),
             ("no prune", ["--no-prune"], {}), ("no geo", ["--no-geo"], {}),
             ("no hull prune", [], {"SGPOSE_RECONSTRUCT_HULL_PRUNE": "false"}),
             ("init sfm", ["--init", "sfm"], {}),
             # the same preset from another random cuboid: what run-to-run noise looks like
             ("seed 1", [], {"SGPOSE_RECONSTRUCT_SEED": "1"})]


def sg(ws: Path, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    exe = [sys.executable, "-m", "sgpose_cli.cli.main", "-q", "-w", str(ws)]
    return subprocess.run(exe + list(args), capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, **(env or {})})


def run_recon(ws: Path, name: str, obj: int, extra: list[str], iters: int | None,
              env: dict | None = None) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.time()
    args = ["reconstruct", "--obj", str(obj), "--force", "--json", "--eval-model",
            str(LMO / "models" / f"obj_{obj:06d}.ply"), *extra]
    if iters:
        args += ["--iterations", str(iters)]
    p = sg(ws, *args, env=env)
    wall = (time.time() - t0) / 60
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if p.returncode != 0:
        return {"name": name, "error": p.stderr.strip().splitlines()[-1] if p.stderr else "?"}
    m = json.loads((ws / "splats" / f"obj_{obj:06d}" / "metrics.json").read_text())
    surf = {f"s_{k}": v for k, v in m.get("surface", {}).items()}
    return {"name": name, "minutes": wall, "surfels": m["surfels"], **m.get("pointcloud", {}),
            **surf,
            "psnr": m.get("heldout_psnr"), "iou": m.get("heldout_mask_iou"),
            "rss_gib": max(rss, before) / 2 ** 20}


def hull_scores(ws: Path, obj: int) -> dict:
    """acc@1/3/5 mm of the visual hull's boundary voxels (2 mm) of the object's views file."""
    from sgpose_cli.bop.io import load_ply
    from sgpose_cli.metrics.recon_metrics import point_cloud_scores
    from sgpose_cli.recon.config import preset
    from sgpose_cli.recon.data import load_view
    from sgpose_cli.recon.init import visual_hull_surface

    cfg = preset("cpu")
    doc = json.loads((ws / "views" / f"obj_{obj:06d}" / "views.json").read_text())
    d = cfg.data
    views = [load_view(Path(doc["dataset"]), r, d.resolution, d.crop_pad, d.min_resolution)
             for r in doc["selected"]]
    gt = load_ply(LMO / "models" / f"obj_{obj:06d}.ply")
    return point_cloud_scores(visual_hull_surface(views, 0.002) * 1000.0, gt.pts, gt.faces)


def row(label: str, r: dict) -> str:
    if "error" in r:
        return f"{label:<22} failed: {r['error']}"
    return (f"{label:<22}{r['minutes']:>7.1f}{r['surfels']:>8}{r['acc@1mm']:>7.3f}"
            f"{r['acc@3mm']:>7.3f}{r['acc@5mm']:>7.3f}{r['comp@5mm']:>8.3f}"
            f"{r['median_mm']:>8.2f}{r['psnr']:>8.2f}{r['iou']:>7.3f}{r['rss_gib']:>7.2f}"
            f"   {r['s_acc@1mm']:.3f} {r['s_acc@3mm']:.3f} {r['s_acc@5mm']:.3f}"
            + ("" if "h_acc@1mm" not in r else
               f"   {r['h_acc@1mm']:.3f} {r['h_acc@3mm']:.3f} {r['h_acc@5mm']:.3f}"
               f"  x{r['acc@5mm'] / max(r['h_acc@5mm'], 1e-9):.2f}"))


def seen_row(label: str, r: dict) -> str:
    """Share of the GT surface some given view sees, share of the centres nearest it, and the
    accuracy of the centres nearest a seen / an unseen part (recon_metrics.seen_samples)."""
    if "error" in r or "seen_surface" not in r:
        return f"{label:<22} -"
    acc = lambda part: " ".join(f"{r[f'acc_{part}@{t}mm']:.3f}" for t in (1, 3, 5))
    return (f"{label:<22}{r['seen_surface']:>8.3f}{r['seen_points']:>8.3f}   {acc('seen')}"
            f"   {acc('unseen')}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--objects", default=",".join(OBJS))
    ap.add_argument("--ablate", default="cat")
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--no-ablations", action="store_true")
    ap.add_argument("--workspace", default=None)
    a = ap.parse_args()
    if not LMO.is_dir():
        print("skipped: ../shared/data/lmo is absent (this benchmark reconstructs real LM-O)")
        return
    ws = Path(a.workspace or tempfile.mkdtemp(prefix="bench_recon_"))
    mirror = ws / "lmo"
    if not (mirror / "test/000002/mask_visib").is_dir():
        p = sg(ws, "masks", "--dataset", str(LMO), "--out", str(mirror))
        assert p.returncode == 0, p.stderr
    names = [n for n in a.objects.split(",") if n]
    for n in names + ([a.ablate] if not a.no_ablations else []):
        p = sg(ws, "select-views", "--dataset", str(mirror), "--scene", "2", "--obj", n, "--n",
               "10", "--min-visib", "0.9")
        assert p.returncode == 0, p.stderr
    head = (f"{'run':<22}{'min':>7}{'surfels':>8}{'acc@1':>7}{'acc@3':>7}{'acc@5':>7}"
            f"{'comp@5':>8}{'med mm':>8}{'PSNR':>8}{'IoU':>7}{'GiB':>7}   surface acc@1/3/5"
            "   hull acc@1/3/5  acc@5 / hull")
    print(f"LM-O, 10 views per object, CPU preset"
          f"{'' if not a.iterations else f' ({a.iterations} iterations)'}; workspace {ws}")
    print(head)
    rows = []
    for n in names:
        r = run_recon(ws, n, OBJS[n], [], a.iterations)
        if "error" not in r:
            r.update({f"h_{k}": v for k, v in hull_scores(ws, OBJS[n]).items()})
        rows.append(r)
        print(row(n, r), flush=True)
    ok = [r for r in rows if "error" not in r]
    if ok:
        mean = {k: sum(r[k] for r in ok) / len(ok) for k in ok[0] if k != "name"}
        mean["surfels"] = int(mean["surfels"])
        print(row("mean", mean))
    print("paper (RTX 3090, ~10 min, LM):  acc 0.409 / 0.625 / 0.904")
    print(f"{'where the views see':<22}{'surface':>8}{'centres':>8}   acc@1/3/5 seen"
          "      acc@1/3/5 unseen")
    for r in rows:
        print(seen_row(r["name"], r))
    if a.no_ablations:
        return
    print(f"ablations on {a.ablate}:")
    for label, extra, env in ABLATIONS:
        print(row(label, run_recon(ws, label, OBJS[a.ablate], extra, a.iterations, env)),
              flush=True)


if __name__ == "__main__":
    main()
