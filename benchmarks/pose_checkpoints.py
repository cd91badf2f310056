"""Real-image scores along a training run: each training checkpoint (`ckpt/last.pt` copies
taken while `train-pose` ran) becomes a model beside the final one (WORKSPACE/pose/NAME_itN/)
and is scored with `eval --model --oracle-boxes`, so the curve shows whether more iterations
would lift the real scores. Prints, per checkpoint, the held-back synthetic validation of the
log and the mean real ADD(S)-0.1d, Proj@5px, MSSD and MSPD.
Before the run has a final model (`--preset P --iterations N`: a run still going or stopped),
each model is built from the export as `train-pose` builds it (the same resolved config, its
hash checked against the checkpoint's; boxes, and the real images it trained on, which the
eval then leaves out).
Run: .venv/bin/python benchmarks/pose_checkpoints.py --workspace WS --dataset WS/lmo
     --snapshots DIR [--name lmo] [--solver patch-pnp] [--preset lite --iterations N]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench_pose import sg  # (its _common import puts the repository on sys.path)

from sgpose_cli import torch_files


def checkpoint_model(final: dict, ckpt: dict, out_dir: Path) -> None:
    """Write out_dir/model.pt: the final model's config, classes and boxes (its loaded
    model.pt) with a loaded checkpoint's weights."""
    from sgpose_cli.pose.infer import MODEL_FORMAT, MODEL_VERSION
    torch_files.save(out_dir / "model.pt", {**final, "format": MODEL_FORMAT,
                                            "version": MODEL_VERSION, "net": ckpt["net"]})


def rebuilt_fields(ws: Path, name: str, preset: str, iterations: int) -> tuple[dict, str]:
    """A final model.pt's fields besides its weights (`infer.model_fields`), rebuilt from
    WS/bop/NAME with the config `train-pose --preset P --iterations N` resolves here; and that
    config's hash."""
    from sgpose_cli.pipeline.train_pose import dataset_classes
    from sgpose_cli.pose.config import pose_preset
    from sgpose_cli.pose.data import index_instances, load_models
    from sgpose_cli.pose.infer import model_fields
    from sgpose_cli.pose.train import config_hash
    from sgpose_cli.steps.config import resolve_checked
    root = ws / "bop" / name
    cfg = resolve_checked("train-pose", pose_preset(preset), {"iterations": iterations}, ws)
    classes = dataset_classes(root, [])
    models = load_models(root, classes, cfg.regions, seed=cfg.seed)
    real = index_instances(root, ["train_real"], classes)
    return model_fields(cfg, classes, models, {(i.scene, i.im_id) for i in real}), \
        config_hash(cfg, classes)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", type=Path, required=True)
    ap.add_argument("--dataset", type=Path, required=True, help="the real BOP dataset")
    ap.add_argument("--snapshots", type=Path, required=True, help="folder of ckpt copies")
    ap.add_argument("--name", default="lmo")
    ap.add_argument("--solver", default="patch-pnp")
    ap.add_argument("--preset", default=None, help="with --iterations: no final model yet")
    ap.add_argument("--iterations", type=int, default=None)
    a = ap.parse_args()
    want_hash = None
    if a.preset is not None:
        final, want_hash = rebuilt_fields(a.workspace, a.name, a.preset, a.iterations)
    else:
        final = torch_files.load(a.workspace / "pose" / a.name / "model.pt", "model")
    rows = []
    for path in sorted(a.snapshots.glob("*.pt")):
        ckpt = torch_files.load(path, "checkpoint")
        if want_hash is not None and ckpt.get("hash") != want_hash:
            raise SystemExit(f"{path}: trained with another config than --preset "
                             f"{a.preset} --iterations {a.iterations} resolves here")
        it, val = int(ckpt["it"]), ckpt["val"]
        out = a.workspace / "pose" / f"{a.name}_it{it:06d}"
        checkpoint_model(final, ckpt, out)
        doc = sg(a.workspace, "eval", "--dataset", str(a.dataset), "--model", str(out),
                 "--oracle-boxes", "--solver", a.solver)
        rows.append((it, val[-1] if val else {}, doc["summary"]["mean_over_objects"]))
    keys = ["add_s_0.1d", "proj_5px", "mssd", "mspd"]
    print(f"{a.workspace}: {a.solver}, oracle boxes; synthetic = held-back validation")
    print(f"{'iteration':>10}{'syn rot deg':>13}{'syn ADD':>9}" + "".join(f"{k:>12}"
                                                                        for k in keys))
    for it, v, m in sorted(rows, key=lambda r: r[0]):
        print(f"{it:>10}{v.get('val_rot_deg', float('nan')):>13.1f}"
              f"{v.get('val_add01', float('nan')):>9.3f}" + "".join(f"{m[k]:>12.3f}"
                                                                   for k in keys))


if __name__ == "__main__":
    main()
