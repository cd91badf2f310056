#!/usr/bin/env bash
# `make demo`: every stage that exists so far, end to end on the generated example dataset.
set -euo pipefail
WS=${1:-demo_ws}
SG="sgpose -w $WS"
DS=$WS/example

echo "== make-example: a procedural BOP dataset (2 textured objects, occlusion) in $DS"
$SG make-example
echo "== validate"
$SG validate --dataset "$DS"
echo "== masks: checks the stored gt_info against the GT mesh renderer, keeps existing masks"
$SG masks --dataset "$DS"
echo "== select-views: 10 uniform views per object with visib_fract >= 0.9"
$SG select-views --dataset "$DS" --obj mug --obj block --n 10 --min-visib 0.9
echo "== reconstruct: the mug's object Gaussian from its 10 views (short demo schedule)"
$SG reconstruct --obj mug --iterations 1000 --resolution 80 --eval-model "$DS/models/obj_000001.ply"
echo "== reconstruct: the block's (no GT scoring)"
$SG reconstruct --obj block --iterations 1000 --resolution 80
echo "== render-view: one view of the reconstructed splat file"
python - "$WS" <<'PY'
import json, sys
from pathlib import Path
ws = Path(sys.argv[1])
v = json.loads((ws / "views/obj_000001/views.json").read_text())["heldout"][0]
(ws / "cam.json").write_text(json.dumps({"cam_K": v["cam_K"], "width": 640, "height": 480}))
(ws / "pose.json").write_text(json.dumps({"cam_R_m2c": v["cam_R_m2c"], "cam_t_m2c": v["cam_t_m2c"]}))
PY
$SG render-view --model "$WS/splats/obj_000001/point_cloud.ply" --camera "$WS/cam.json" \
  --pose "$WS/pose.json" --out "$WS/render_view.npz" --png "$WS/render_view.png"
echo "== eval: a scorer check (no pose network yet): GT poses moved by 0-30 mm along the ray"
python - "$DS" "$WS/results/gtshift_example-test.csv" <<'PY'
import sys
from pathlib import Path
import numpy as np
from sgpose_cli.bop.results import format_results
from sgpose_cli.metrics.evaluate import gt_as_results
ests = gt_as_results(Path(sys.argv[1]), "test")
for k, e in enumerate(ests):
    t = e["t"].ravel()
    e["t"] = (t + (k % 7) * 5.0 * t / np.linalg.norm(t)).reshape(3, 1)
Path(sys.argv[2]).parent.mkdir(parents=True, exist_ok=True)
Path(sys.argv[2]).write_text(format_results(ests))
PY
$SG eval --dataset "$DS" --results "$WS/results/gtshift_example-test.csv"
echo "== render-occluded: 24 tabletop images of both object Gaussians (masks, depth, XYZ), scored against the GT meshes"
$SG render-occluded --obj mug,block --n 24 --chunk-size 12 --eval-model "$DS/models"
echo "== export-bop: a self-contained BOP training set, with the real views no object holds out"
$SG export-bop --include-real
$SG validate --dataset "$WS/bop/example" --split train_pbr
echo "== train-pose: the GDR-Net-style network on the export (tiny preset: a smoke run, not a model)"
$SG train-pose --dataset "$WS/bop/example" --preset tiny
echo "== eval --model: its poses on the real test images (oracle boxes), scored as eval --results"
$SG eval --dataset "$DS" --model "$WS/pose/example" --oracle-boxes
echo "== eval --model --box-fit: the same rotations, each translation fitted to its box on the object Gaussian"
$SG eval --dataset "$DS" --model "$WS/pose/example" --oracle-boxes --box-fit
echo "== eval --model --refine: the poses of 4 test images refined on the object Gaussians with the network's masks"
python - "$DS" "$WS/results/demo_targets.json" <<'PY'
import json, sys
from pathlib import Path
t = json.loads((Path(sys.argv[1]) / "test_targets_bop19.json").read_text())
Path(sys.argv[2]).write_text(json.dumps([x for x in t if x["im_id"] < 4]))
PY
$SG eval --dataset "$DS" --model "$WS/pose/example" --oracle-boxes --refine --targets "$WS/results/demo_targets.json"
echo "== refine: GT poses moved by 6 deg / 10 mm (6 images), refined with the GT masks (oracle) and scored"
python - "$DS" "$WS/results/gtmoved_example-test.csv" <<'PY'
import sys
from pathlib import Path
import numpy as np
from sgpose_cli.bop.results import format_results
from sgpose_cli.geometry.rotations import axis_angle_matrix
from sgpose_cli.metrics.evaluate import gt_as_results
rng = np.random.default_rng(0)
ests = [e for e in gt_as_results(Path(sys.argv[1]), "test") if e["im_id"] < 6]
for e in ests:
    ax, d = rng.normal(size=3), rng.normal(size=3)
    e["R"] = axis_angle_matrix(np.radians(6), ax / np.linalg.norm(ax)) @ e["R"]
    e["t"] = e["t"] + 10.0 * (d / np.linalg.norm(d)).reshape(3, 1)
Path(sys.argv[2]).write_text(format_results(ests))
PY
$SG refine --dataset "$DS" --results "$WS/results/gtmoved_example-test.csv" --masks oracle
$SG eval --dataset "$DS" --results "$WS/results/gtmoved_example-test.csv"
$SG eval --dataset "$DS" --results "$WS/results/gtmoved-refined_example-test.csv"
echo "== status"
$SG status
echo
echo "outputs:"
echo "  dataset          $DS"
echo "  views            $WS/views/obj_00000{1,2}/views.json (+ views.png)"
echo "  object Gaussian  $WS/splats/obj_000001/{point_cloud.ply,metrics.json,train_curve.png,views.png,turntable.gif,depth_error.png}"
echo "  render-view      $WS/render_view.{npz,png}"
echo "  training split   $WS/train_pbr/ (+ $WS/xyz_crop/train_pbr/, $WS/generate_eval/train_pbr.json)"
echo "  BOP export       $WS/bop/example/{train_pbr,train_real,models,models_eval,gdrnpp} (GDRNPP layout: train_pbr/xyz_crop/)"
echo "  pose model       $WS/pose/example/{model.pt,train_curve.png,log.json}"
echo "  pose results     $WS/results/sgpose-example-patch-pnp_example-test{.csv,_overlays.png}"
echo "  refined poses    $WS/results/sgpose-example-patch-pnp-refined_example-test.csv, $WS/results/gtmoved-refined_example-test.csv"
echo "  eval report      $WS/eval/gtshift_example-test/{summary.json,errors.csv,recall_curves.png}"
