"""The basin of `sgpose refine` on real LM-O: success rate against the initial error.

From the GT poses of real LM-O test instances (none of the reconstruction views), perturbed by
a rotation of D degrees about a random axis and a translation of T mm in a random direction
(depth and lateral alike), each instance is refined against its real image with the object
Gaussian of an LM-O workspace (e.g. bench_pose.py's: `select-views` + `reconstruct --preset
cpu`), with GT masks (the oracle row) and without masks; the first failures with GT masks
are drawn to WS/refine_failures.png. `--masks photometric`: no masks and no colour posterior
(`colour_bins` 0, the former refiner), the baseline of the `none` rows in the same run.
`--masks network --model WS/pose/NAME`: the network's visible and full masks on the perturbed
pose's projected box (as `refine --model`, the network's depth kept unless `net_mask_depth`,
fused with the colour posterior; `network-raw` the same masks unfused, `net_mask_colour` false;
an instance whose network masks call it occluded, `net_mask_min_visible`, keeps its start as
there, or is refined without masks with `occluded_without_masks`, and the `gated` column gives
their share). The baseline in the same run is the perturbed pose itself (no refinement), and
the last column the held-depth ceiling: the success of the start's depth with the rotation and
projected centre exact (what a refiner that keeps the depth, as with the network's masks or
none, can reach); the CAD upper bound refines with surfels sampled on the GT meshes
(`metrics/cad_surfels.py`, threshold calibrated on the same views) from the same starts.
Success: ADD(S) < 0.1 d against the GT mesh (scoring only). Prints success before / after, the
median rotation and translation errors after, and the milliseconds per instance; then the
success after refinement per visible fraction of the instances (0.3-0.6, 0.6-0.9, 0.9-1). With
`--masks network` the first instances' network masks, colour posteriors and the two fused are
drawn to WS/refine_network_masks.png.
With `--box fit,...` the masked rows also run after `eval --model --box-fit`'s first stage:
the start's translation fitted to the instance's GT visible box (the oracle detection of
`--oracle-boxes`) where the masks call the object unoccluded; `fit` leaves the fitted as
fitted (the default of `eval --model --box-fit --refine`), `fit-refine` refines them,
`fit-refine-fit` fits the box again at the refined rotation.
With `--megapose CSV` (MegaPose's public LM-O estimates, bop_toolkit
`bop_toolkit_lib/tests/data/results_sub/cnos-fastsammegapose_lmo-test_*.csv`), its top estimate
per target of the chosen objects on every `--image-step`-th image is refined by `sgpose refine`
(GT masks, no masks, and no masks without the colour posterior) and all are scored by `sgpose
eval` on the same targets: does our Gaussian improve another method's poses?
With `--dataset WS/bop/NAME --split train_pbr` the instances are synthetic images of the
export (rendered from the same Gaussians, with depth), scored against the export's own point
clouds; `--depth off,on` adds the RGB-D refinement (median-depth step and ICP first).
Run: .venv/bin/python benchmarks/bench_refine.py --workspace WS [--objects ape,cat,driller]
     [--per-object 20] [--starts 0/0,10/30,20/60] [--masks oracle,none,photometric]
     [--depth off[,on]] [--box off,fit,fit-refine,fit-refine-fit]
     [--dataset DIR --split test|train_pbr] [--cad] [--megapose CSV --image-step 4]
     [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import ast
import itertools
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from _common import LMO

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import load_scene
from sgpose_cli.geometry.rotations import axis_angle_matrix, geodesic_deg
from sgpose_cli.metrics.pose_error import add, adi
from sgpose_cli.pipeline.eval_model import box_fit_estimate, box_fitter
from sgpose_cli.pipeline.refine import MaskSource, object_surfels
from sgpose_cli.refine.config import RefineConfig
from sgpose_cli.refine.pose import refine_pose
from sgpose_cli.refine.rgb import (Observation, Refined, mask_trust, network_observation,
                                   projected_box)
from sgpose_cli.steps.config import with_values
from sgpose_cli.views.views_file import load_views, views_path

OBJS = {"ape": 1, "can": 5, "cat": 6, "driller": 8, "eggbox": 10}
SYMMETRIC = {10}
NETWORK = {"network", "network-raw"}        # mask kinds read from the network (--model)
BOX_MODES = ("off", "fit", "fit-refine", "fit-refine-fit")


def instances(ws: Path, ds: io.BopDataset, obj: int, n: int, min_visib: float = 0.3,
              split: str = "test", exclude: frozenset = frozenset()) -> list:
    """Up to n instances of obj (visib_fract >= min_visib) in the split: for the real test
    split none of its views, and none of the images in exclude ((scene, im) pairs)."""
    used = {r["im_id"] for r in load_views(views_path(ws, obj))["selected"]} \
        if split == "test" else set()
    out = []
    for sc in ds.scene_ids(split):
        scene = load_scene(ds, split, sc, need_info=True)
        for im in sorted(scene.gt):
            for k, g in enumerate(scene.gt[im]):
                if g["obj_id"] == obj and im not in used and (sc, im) not in exclude and \
                        scene.gt_info[im][k]["visib_fract"] >= min_visib:
                    out.append((scene, im, k))
    step = max(1, len(out) // n)
    return out[::step][:n]


def perturb(R, t, deg: float, mm: float, rng: np.random.Generator):
    ax, d = rng.normal(size=3), rng.normal(size=3)
    return (axis_angle_matrix(np.radians(deg), ax / np.linalg.norm(ax)) @ R,
            t + mm / 1000.0 * d / np.linalg.norm(d))


def success(R, t, R_g, t_g, pts_mm: np.ndarray, diameter: float, sym: bool) -> bool:
    fn = adi if sym else add
    return fn(R, t.reshape(3, 1) * 1000, R_g, t_g.reshape(3, 1) * 1000, pts_mm) < 0.1 * diameter


def run_rows(ws: Path, ds: io.BopDataset, objs: list[int], a, surfels: dict) -> list[dict]:
    """Every (source, masks, start) cell over every instance."""
    models = {o: io.load_ply(ds.model_path(o, eval_models=True)) for o in objs}
    info = io.load_models_info(ds.models_dir(True) / "models_info.json")
    cfg = a.cfg
    torch.set_num_threads(cfg.threads)
    starts = [tuple(float(x) for x in s.split("/")) for s in a.starts.split(",")]
    rows, failures, sheet = [], [], []
    sp = a.split
    net = MaskSource(ds, sp, None, a.model) if NETWORK & set(a.masks.split(",")) else None
    fitter = box_fitter(ws, objs, cfg) if a.box != "off" else None
    for o in objs:
        pts = models[o].pts[::max(1, len(models[o].pts) // 1000)]
        # with the network's masks, none of the images it trained on (for every row)
        items = instances(ws, ds, o, a.per_object, split=sp,
                          exclude=net.model.real_images if net is not None else frozenset())
        for scene, im, k in items:
            g = scene.gt[im][k]
            R_g, t_g = g["cam_R_m2c"], g["cam_t_m2c"].ravel() / 1000.0
            img = io.read_image(ds.rgb_path(sp, scene.scene_id, im)).astype(np.float32) / 255
            vis = io.read_mask(ds.mask_path(sp, scene.scene_id, im, k, visib=True))
            full = io.read_mask(ds.mask_path(sp, scene.scene_id, im, k))
            K = scene.camera[im]["cam_K"]
            box = scene.gt_info[im][k]["bbox_visib"]
            dpath = ds.depth_path(sp, scene.scene_id, im)
            depth = (io.read_image(dpath).astype(np.float32) * scene.camera[im]["depth_scale"]
                     / 1000.0) if dpath.is_file() else None
            for si, (deg, mm) in enumerate(starts):
                rng = np.random.default_rng([o, im, k, si])
                R0, t0 = perturb(R_g, t_g, deg, mm, rng)
                ok0 = success(R0, t0, R_g, t_g, pts, info[o]["diameter"], o in SYMMETRIC)
                # what a refiner that holds the depth can reach at best: the rotation and the
                # projected centre exact, the start's depth kept
                ceil = success(R_g, t_g * (t0[2] / t_g[2]), R_g, t_g, pts, info[o]["diameter"],
                               o in SYMMETRIC)
                for (src, s), mk, dm, bx in itertools.product(
                        surfels.items(), a.masks.split(","), a.depth.split(","),
                        a.box.split(",")):
                    if bx != "off" and (src != "gaussian" or mk in ("none", "photometric")):
                        continue    # the box fit takes its gate from the masks
                    if dm == "on" and depth is None:
                        raise SystemExit(f"--depth on: {dpath} is missing")
                    # the same-run baselines: "photometric", no masks and no colour
                    # posterior (the former refiner); "network-raw", the network's masks unfused
                    c = replace(cfg, colour_bins=0) if mk == "photometric" else \
                        replace(cfg, net_mask_colour=False) if mk == "network-raw" else cfg
                    source = "network" if mk in NETWORK else mk
                    if source == "network":  # on the perturbed pose's box, as refine --model
                        m = net.get(scene, im, o, img, K, projected_box(s[o], K, R0, t0), t0)
                    else:
                        m = (vis.astype(np.float32), full.astype(np.float32)) \
                            if mk == "oracle" else (None, None)
                    masked = Observation(img, K, *m, depth, **mask_trust(c, source))
                    if mk == "network" and si == 0 and len(sheet) < 6 and src == "gaussian":
                        sheet.append(mask_panels(s[o], masked, R_g, t_g, full, cfg))
                    # as refine --model and eval --model --refine: an instance whose network
                    # masks call it occluded (`net_mask_min_visible`, "gated") keeps its start
                    # (obs None) or goes without masks (`occluded_without_masks`)
                    network = source == "network" and m[0] is not None
                    obs = network_observation(c, img, K, *m, depth) if network else masked
                    gated = network and (obs is None or not obs.masked)
                    # eval --model --box-fit's own step: the start's translation fitted to the
                    # oracle detection box (the GT visible box) where the masks call it unoccluded
                    e = {"R": R0, "t": t0 * 1000.0, "roi": {"vis": m[0], "full": m[1]},
                         "time_s": 0.0}
                    if bx != "off" and m[0] is not None:
                        box_fit_estimate(fitter, e, box, K, o, img.shape[1::-1])
                    fit, tb = bool(e.get("box_fitted")), e["t"] / 1000.0
                    if obs is None or (fit and bx == "fit"):   # "fit": the fitted as fitted
                        r = Refined(R0, tb, float("nan"))
                    else:
                        r = refine_pose(s[o], obs, [(R0, tb)], c, use_depth=dm == "on")
                    if fit and bx == "fit-refine-fit":   # the box again at the refined rotation
                        tr = fitter.fit(o, r.R, r.t, K, box)
                        r = r if tr is None else replace(r, t=tr)
                    ok = success(r.R, r.t, R_g, t_g, pts, info[o]["diameter"],
                                 o in SYMMETRIC)
                    if not ok and mk == "oracle" and len(failures) < 6:
                        failures.append(failure_overlay(img, K, r, R_g, t_g, models[o],
                                                        f"obj {o} im {im} {deg:g}/{mm:g}"))
                    rows.append({"obj": o, "im": im, "src": src,
                                 "masks": mk if bx == "off" else f"{mk}+{bx}", "depth": dm,
                                 "start": f"{deg:g} deg / {mm:g} mm", "before": ok0,
                                 "after": ok, "ceiling": ceil,
                                 "rot": float(geodesic_deg(r.R, R_g)),
                                 "mm": float(np.linalg.norm(r.t - t_g) * 1000),
                                 "ms": r.seconds * 1000, "gated": gated,
                                 "visib": scene.gt_info[im][k]["visib_fract"]})
        print(f"  obj {o}: {len(items)} instances done", flush=True)
    if sheet:
        from sgpose_cli.figures import save_grid
        save_grid(ws / "refine_network_masks.png", sheet, ["image", "network full mask",
                  "colour posterior", "fused (net_mask_colour)", "GT full mask"],
                  colorbars={1: "probability"})
        print(f"  the network's masks, the posterior and the fused masks: "
              f"{ws / 'refine_network_masks.png'}")
    if failures:
        from sgpose_cli.pose.overlays import overlay_sheet
        sheet = ws / ("refine_failures.png" if sp == "test" else f"refine_failures_{sp}.png")
        overlay_sheet(sheet, failures)
        print(f"  failures (oracle masks): {sheet}")
    return rows


def mask_panels(s, obs: Observation, R_g, t_g, full_gt: np.ndarray, cfg) -> list:
    """One row of the network-mask sheet at the GT pose's last-level ROI: the image, the
    network's full mask, the colour posterior, the two fused, the GT full mask."""
    from sgpose_cli.figures import Panel
    from sgpose_cli.refine.rgb import _Level, crops
    last = len(cfg.levels) - 1
    plain = replace(obs, colour_fuse=False)
    lv = _Level(s, plain, R_g, t_g, R_g, t_g, last, cfg)
    lf = _Level(s, replace(obs, colour_fuse=True), R_g, t_g, R_g, t_g, last, cfg)
    sharp = crops(replace(plain, full=full_gt.astype(np.float32)), lv.fr)
    post = lf._posterior(sharp["image"])
    scalar = lambda a: Panel(a, "viridis", 0.0, 1.0)  # noqa: E731
    return [Panel((np.clip(sharp["image"], 0, 1) * 255).astype(np.uint8)), scalar(lv.cr["full"]),
            scalar(post), scalar(lf.cr["full"]), scalar(sharp["full"])]


def failure_overlay(img: np.ndarray, K: np.ndarray, r, R_g: np.ndarray, t_g: np.ndarray,
                    model, label: str):
    """A pose overlay of a failed refinement: the GT mesh's box at the GT (blue) and at the
    refined pose (green), cropped to the GT projection."""
    from sgpose_cli.geometry.camera import project_pts
    from sgpose_cli.pose.overlays import PoseOverlay, box_corners
    lo, hi = model.pts.min(0) / 1000.0, model.pts.max(0) / 1000.0
    uv = project_pts(model.pts[::50] / 1000.0, K, R_g, t_g)
    box = [*uv.min(0), *(uv.max(0) - uv.min(0))]
    return PoseOverlay((img * 255).astype(np.uint8), K, r.R, r.t * 1000.0, R_g, t_g * 1000.0,
                       box, box_corners(lo, hi - lo), label)


def cell(rs: list[dict]) -> str:
    """Success rate before > after refinement."""
    return f"{np.mean([r['before'] for r in rs]):.2f}>{np.mean([r['after'] for r in rs]):.2f}"


def cell_keys(rows: list[dict]) -> list[tuple]:
    """The (source, masks, depth, start) of every cell, the starts in increasing order."""
    return sorted({(r["src"], r["masks"], r["depth"], r["start"]) for r in rows},
                  key=lambda k: (k[0], k[1], k[2], float(k[3].split()[0])))


def table(rows: list[dict], names: dict[int, str]) -> None:
    keys = cell_keys(rows)
    objs = sorted({r["obj"] for r in rows})
    print(f"\n{'source':<9}{'masks':<24}{'depth':<6}{'start':<16}" +
          "".join(f"{names[o]:>14}" for o in objs) + f"{'mean':>14}{'rot med':>9}{'mm med':>8}"
          f"{'ms':>7}{'gated':>7}{'held-depth ceiling':>20}")
    for src, mk, dm, st in keys:
        sel = [r for r in rows if (r["src"], r["masks"], r["depth"], r["start"]) ==
               (src, mk, dm, st)]
        per = [[r for r in sel if r["obj"] == o] for o in objs]
        mean_b = np.mean([np.mean([r["before"] for r in rs]) for rs in per])
        mean_a = np.mean([np.mean([r["after"] for r in rs]) for rs in per])
        print(f"{src:<9}{mk:<24}{dm:<6}{st:<16}" + "".join(f"{cell(rs):>14}" for rs in per) +
              f"{mean_b:>8.2f}>{mean_a:.2f}{np.median([r['rot'] for r in sel]):>9.1f}"
              f"{np.median([r['mm'] for r in sel]):>8.1f}{np.median([r['ms'] for r in sel]):>7.0f}"
              f"{np.mean([r['gated'] for r in sel]):>7.2f}"
              f"{np.mean([np.mean([r['ceiling'] for r in rs]) for rs in per]):>20.2f}")


VISIB_BINS = ((0.3, 0.6), (0.6, 0.9), (0.9, 1.01))


def by_visibility(rows: list[dict]) -> None:
    """Success after refinement per visible fraction of the instances (where it fails)."""
    heads = [f"visib {lo:.1f}-{min(hi, 1.0):.1f}" for lo, hi in VISIB_BINS]
    print(f"\nby visible fraction: success after (instances)\n{'source':<9}{'masks':<24}"
          f"{'depth':<6}{'start':<16}" + "".join(f"{h:>16}" for h in heads))
    for key in cell_keys(rows):
        sel = [r for r in rows if (r["src"], r["masks"], r["depth"], r["start"]) == key]
        cells = []
        for lo, hi in VISIB_BINS:
            b = [r["after"] for r in sel if lo <= r["visib"] < hi]
            cells.append(f"{np.mean(b):.2f} ({len(b)})" if b else "-")
        print(f"{key[0]:<9}{key[1]:<24}{key[2]:<6}{key[3]:<16}" +
              "".join(f"{c:>16}" for c in cells))


def sg(ws: Path, *args: str, env: dict | None = None) -> dict:
    """One sgpose command with --json (env: variables added to this one's); its document."""
    import json
    import os
    import subprocess
    import sys

    from _common import REPO
    p = subprocess.run([sys.executable, "-m", "sgpose_cli.cli.main", "-q", "-w", str(ws), *args,
                        "--json"], capture_output=True, text=True, cwd=REPO,
                       env={**os.environ, **(env or {})})
    if p.returncode != 0:
        raise SystemExit(f"sgpose {' '.join(args)} failed:\n{p.stderr}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def megapose(ws: Path, ds: io.BopDataset, objs: list[int], csv: Path, step: int) -> None:
    """MegaPose's top estimate per target (every step-th image) before and after refine."""
    import json

    from sgpose_cli.bop.results import format_results, load_results
    targets = [t for t in io.load_targets(ds.targets_path()) if t["obj_id"] in objs]
    ims = sorted({(t["scene_id"], t["im_id"]) for t in targets})[::step]
    keep = set(ims)
    targets = [t for t in targets if (t["scene_id"], t["im_id"]) in keep]
    best: dict = {}
    for e in load_results(csv):
        key = (e["scene_id"], e["im_id"], e["obj_id"])
        if key[:2] in keep and e["obj_id"] in objs and \
                (key not in best or e["score"] > best[key]["score"]):
            best[key] = e
    tfile = ws / "results" / "megapose_targets.json"
    tfile.parent.mkdir(parents=True, exist_ok=True)
    tfile.write_text(json.dumps(targets))
    keys = ["add_s_0.1d", "proj_5px", "mssd", "mspd"]
    print(f"\nMegaPose (CNOS detections), {len(best)} estimates on {len(ims)} images, "
          f"{len(targets)} targets; mean over objects")
    print(f"{'':<24}" + "".join(f"{k:>12}" for k in keys) + f"{'ms':>8}")
    # photometric: no masks and no colour posterior (the former refiner), nomask's baseline
    for label in ("oracle", "nomask", "photometric"):
        src = ws / "results" / f"megapose-{label}_lmo-test.csv"
        src.write_text(format_results(best.values()))
        r = sg(ws, "refine", "--dataset", str(ds.root), "--results", str(src), *(
            ["--masks", "oracle"] if label == "oracle" else []), "--depth", "off",
            env={"SGPOSE_REFINE_COLOUR_BINS": "0"} if label == "photometric" else None)
        out = Path(r["outputs"]["results"])
        for name, f in ((f"before ({label} run)", src), (f"refined, {label}", out)):
            if name.startswith("before") and label != "oracle":
                continue
            doc = sg(ws, "eval", "--dataset", str(ds.root), "--results", str(f), "--targets",
                     str(tfile), "--out", str(ws / "eval" / f.stem))
            m = doc["summary"]["mean_over_objects"]
            t_img = {(e["scene_id"], e["im_id"]): e["time"] for e in load_results(f)}
            t_src = {(e["scene_id"], e["im_id"]): e["time"] for e in best.values()}
            ms = sum(t_img[k] - t_src[k] for k in t_img) / max(1, len(best)) * 1000
            print(f"{name:<24}" + "".join(f"{m[k]:>12.3f}" for k in keys) +
                  (f"{ms:>8.0f}" if f == out else ""))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", type=Path, required=True)
    ap.add_argument("--dataset", type=Path, default=None, help="[WS/lmo, masks included]")
    ap.add_argument("--objects", default="ape,cat,driller")
    ap.add_argument("--per-object", type=int, default=20)
    ap.add_argument("--starts", default="0/0,10/30,20/60", help="deg/mm,...")
    ap.add_argument("--masks", default="oracle,none",
                    help="oracle, none, photometric (no masks, colour_bins 0: the baseline of "
                         "none), network (needs --model) and network-raw (its masks not fused "
                         "with the colours, net_mask_colour false: the baseline of network), "
                         "comma-separated")
    ap.add_argument("--model", type=Path, default=None,
                    help="WS/pose/NAME: the network's masks on each perturbed pose's box")
    ap.add_argument("--box", default="off",
                    help="off, fit (the start's translation fitted to the GT visible box, the "
                         "oracle detection, as eval --model --box-fit, the fitted left as "
                         "fitted), fit-refine (then refined), fit-refine-fit (then fitted "
                         "again at the refined rotation), comma-separated; with masks only")
    ap.add_argument("--depth", default="off", help="off, on or off,on (RGB-D needs depth/)")
    ap.add_argument("--split", default="test", help="test (real) or an export's train_pbr")
    ap.add_argument("--threshold", type=float, default=None,
                    help="silhouette alpha level instead of the one calibrated on the views "
                         "(0.5: the generator's mask definition, for synthetic images)")
    ap.add_argument("--cad", action="store_true", help="also the CAD-surfel upper bound")
    ap.add_argument("--megapose", type=Path, default=None, help="MegaPose's LM-O results CSV")
    ap.add_argument("--image-step", type=int, default=4)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a RefineConfig value, e.g. depth_weight=0 (repeatable)")
    a = ap.parse_args()
    if set(a.box.split(",")) - set(BOX_MODES):
        ap.error(f"--box: one of {', '.join(BOX_MODES)}")
    if NETWORK & set(a.masks.split(",")) and a.model is None:
        ap.error("--masks network needs --model WS/pose/NAME")
    try:
        a.cfg = with_values(RefineConfig(), {k: ast.literal_eval(v) for k, v in
                                             (kv.split("=", 1) for kv in a.set)})
    except (KeyError, ValueError, SyntaxError) as e:
        ap.error(f"--set {' '.join(a.set)}: {e}")
    if a.cfg.problems():
        key, msg = a.cfg.problems()[0]
        ap.error(f"--set {key}: {msg}")
    if not LMO.is_dir():
        print("skipped: ../shared/data/lmo is absent")
        return
    ws = a.workspace
    ds = io.BopDataset(a.dataset or ws / "lmo")
    objs = [OBJS[n] for n in a.objects.split(",")]
    surfels = {"gaussian": {o: object_surfels(ws, o) for o in objs}}
    for o, s in surfels["gaussian"].items():
        print(f"  obj {o}: silhouette threshold calibrated on its views {s.threshold:.3f}")
        if a.threshold is not None:
            s.threshold = a.threshold
    if a.cad:
        import shutil

        from sgpose_cli.metrics.cad_surfels import write_cad_splats
        for o in objs:          # the same views (their threshold calibration), CAD surfels
            shutil.copytree(ws / "views" / f"obj_{o:06d}", ws / "cad" / "views" / f"obj_{o:06d}",
                            dirs_exist_ok=True)
            ply = ws / "cad" / "splats" / f"obj_{o:06d}" / "point_cloud.ply"
            if not ply.is_file():
                write_cad_splats(ds.model_path(o), ply.parent)
        surfels["cad"] = {o: object_surfels(ws / "cad", o) for o in objs}
    t0 = time.time()
    if a.per_object > 0:
        rows = run_rows(ws, ds, objs, a, surfels)
        table(rows, {v: k for k, v in OBJS.items()})
        by_visibility(rows)
        print(f"\n{len(rows)} refinements in {(time.time() - t0) / 60:.1f} min")
    if a.megapose is not None:
        megapose(ws, ds, objs, a.megapose, a.image_step)


if __name__ == "__main__":
    main()
