"""The whole CAD-free protocol on real LM-O, with the CAD upper baseline in the same run.

Per object: 10 views (`select-views --min-visib 0.9`), `reconstruct --preset cpu`,
`render-occluded` + `export-bop --include-real --real-scope all` (the views as real training
images), `train-pose`, `eval --model --oracle-boxes` on the real images no stage trained on,
with each solver's translation as the network gives it and fitted to the box (`--box-fit`).
The baseline repeats generation, training and evaluation from surfel models sampled on the GT
meshes (`metrics/cad_surfels.py`) with the same views, seeds and settings. Prints per object and
mean ADD(S)-0.1d, Proj@5px, MSSD, MSPD for both sources, the inference time per instance and the
time of every stage. Every stage is a resumable sgpose step, so an interrupted run continues
where it stopped.
Run: .venv/bin/python benchmarks/bench_pose.py --workspace /tmp/bench_pose [--n 2000]
     [--preset lite] [--iterations N] [--solver patch-pnp,ransac] [--real-scope all|free]
     [--objects ape,cat,driller] [--sources gaussian,cad] [--tta] (--objects: a subset of the
     five, default all; --sources: either source alone, for a long run that has no time for
     the other; --tta: Patch-PnP's rows also with `eval --tta`, beside the plain ones; --quick:
     the example dataset, tiny preset)
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from _common import LMO, REPO

OBJS = {"ape": 1, "can": 5, "cat": 6, "driller": 8, "eggbox": 10}


def sg(ws: Path, *args: str) -> dict:
    """Run one sgpose step with --json; returns its document and wall seconds."""
    t0 = time.time()
    p = subprocess.run([sys.executable, "-m", "sgpose_cli.cli.main", "-q", "-w", str(ws), *args,
                        "--json"], capture_output=True, text=True, cwd=REPO)
    if p.returncode != 0:
        raise SystemExit(f"sgpose {' '.join(args)} failed:\n{p.stderr}")
    doc = json.loads(p.stdout.strip().splitlines()[-1])
    doc["wall_s"] = time.time() - t0
    return doc


def cad_workspace(ws: Path, ids: list[int], models: Path) -> Path:
    """A second workspace: the same views files, splats sampled from the GT meshes."""
    sys.path.insert(0, str(REPO))
    from sgpose_cli.metrics.cad_surfels import write_cad_splats
    cad = ws / "cad"
    for o in ids:
        src = ws / "views" / f"obj_{o:06d}"
        shutil.copytree(src, cad / "views" / src.name, dirs_exist_ok=True)
        ply = cad / "splats" / f"obj_{o:06d}" / "point_cloud.ply"
        if not ply.is_file():
            write_cad_splats(models / f"obj_{o:06d}.ply", ply.parent)
    return cad


def pipeline(ws: Path, objs: str, dataset: Path, a, times: dict, label: str) -> dict:
    """render-occluded -> export-bop -> train-pose -> eval --model with each solver; returns
    the eval docs by solver. The symmetries are the user's knowledge of the objects (here the
    dataset's models_info.json, of which export-bop reads only the symmetry keys)."""
    symmetries = dataset / "models" / "models_info.json"
    t = sg(ws, "render-occluded", "--obj", objs, "--n", str(a.n))
    times[f"{label} render-occluded"] = t["wall_s"]
    t = sg(ws, "export-bop", "--include-real", "--real-scope", a.real_scope, "--symmetries",
           str(symmetries))
    times[f"{label} export-bop"] = t["wall_s"]
    name = Path(t["outputs"]["dataset"]).name
    extra = ["--iterations", str(a.iterations)] if a.iterations else []
    t = sg(ws, "train-pose", "--dataset", str(ws / "bop" / name), "--preset", a.preset, *extra)
    times[f"{label} train-pose"] = t["wall_s"]
    docs = {}
    runs = [(s, tta) for s in a.solver.split(",")
            for tta in ([[], ["--tta"]] if a.tta and s == "patch-pnp" else [[]])]
    for solver, tta in runs:
        for fit in ([], ["--box-fit"]):
            key = solver + (" + tta" if tta else "") + (" + box fit" if fit else "")
            t = sg(ws, "eval", "--dataset", str(dataset), "--model", str(ws / "pose" / name),
                   "--oracle-boxes", "--solver", solver, *tta, *fit)
            times[f"{label} eval --model ({key})"] = t["wall_s"]
            docs[key] = t
    return docs


def table(objs: dict, dataset: Path, a, solver: str, runs: dict, keys: list) -> None:
    """One solver's per-object table, a column pair per source run (G: Gaussian, CAD)."""
    first = next(iter(runs.values()))
    print(f"\n{dataset.name} real test images, oracle boxes, {a.preset} preset, {solver}; "
          f"{first['instances']} instances (targets excluded: reconstruction views "
          f"{first['excluded_reconstruction_views']}, real training images "
          f"{first['excluded_real_training_images']})")
    print(f"{'object':<10}" + "".join(f"{lab + ' ' + k:>16}" for k in keys for lab in runs))
    for name, o in objs.items():
        print(f"{name:<10}" + "".join(
            f"{d['per_object'].get(str(o), {}).get(k, float('nan')):>16.3f}"
            for k in keys for d in runs.values()))
    print(f"{'mean':<10}" + "".join(f"{d['summary']['mean_over_objects'][k]:>16.3f}"
                                    for k in keys for d in runs.values()))
    print("inference: " + ", ".join(f"{d['ms_per_instance']} ms per instance ({lab})"
                                    for lab, d in runs.items()))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", type=Path, required=True)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--preset", default="lite")
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--solver", default="patch-pnp,ransac", help="comma-separated")
    ap.add_argument("--real-scope", default="all", choices=["free", "all"],
                    help="export-bop --real-scope: all puts every reconstruction view in "
                         "train_real (on LM-O every image is some object's test image, so "
                         "free leaves it empty); eval then scores none of them")
    ap.add_argument("--tta", action="store_true",
                    help="also Patch-PnP with test-time augmentation (eval --tta)")
    ap.add_argument("--objects", default=",".join(OBJS),
                    help=f"comma-separated, of {', '.join(OBJS)}")
    ap.add_argument("--sources", default="gaussian,cad",
                    help="comma-separated, of gaussian (the CAD-free protocol) and cad (the "
                         "upper baseline from the GT meshes)")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    sources = a.sources.split(",")
    if any(x not in ("gaussian", "cad") for x in sources):
        ap.error(f"--sources {a.sources}: expected gaussian, cad or both")
    ws, times = a.workspace, {}
    if a.quick:
        objs, ids = {"mug": 1, "block": 2}, [1, 2]
        sg(ws, "make-example", "--n", "30")
        dataset, recon = ws / "example", ["--iterations", "600", "--resolution", "64"]
        a.preset, a.n, a.iterations = "tiny", min(a.n, 24), a.iterations or 10
    else:
        if not LMO.is_dir():
            print("skipped: ../shared/data/lmo is absent")
            return
        names = a.objects.split(",")
        unknown = [n for n in names if n not in OBJS]
        if unknown:
            ap.error(f"--objects {unknown[0]}: expected some of {', '.join(OBJS)}")
        objs = {n: OBJS[n] for n in names}
        ids, recon = list(objs.values()), ["--preset", "cpu"]
        dataset = ws / "lmo"
        if not (dataset / "test/000002/mask_visib").is_dir():
            sg(ws, "masks", "--dataset", str(LMO), "--out", str(dataset))
    names = ",".join(objs)
    sg(ws, "select-views", "--dataset", str(dataset), "--obj", names, "--n", "10",
       "--min-visib", "0.9" if not a.quick else "0.6")
    docs = {}
    if "gaussian" in sources:
        times["reconstruct (all objects)"] = sg(ws, "reconstruct", "--obj", names,
                                                *recon)["wall_s"]
        docs["G"] = pipeline(ws, names, dataset, a, times, "gaussian")
    if "cad" in sources:
        cad = cad_workspace(ws, ids, dataset / "models")
        docs["CAD"] = pipeline(cad, names, dataset, a, times, "cad")
    keys = ["add_s_0.1d", "proj_5px", "mssd", "mspd"]
    for solver in next(iter(docs.values())):   # each solver (and tta), then box-fitted
        table(objs, dataset, a, solver, {lab: d[solver] for lab, d in docs.items()}, keys)
    for k, v in times.items():
        print(f"  {k:<52}{v / 60:>8.1f} min")


if __name__ == "__main__":
    main()
