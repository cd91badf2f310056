"""`sgpose train-pose` as a step: one unit per exported dataset, resumable from its checkpoint;
writes WORKSPACE/pose/NAME/ (model.pt, ckpt/, config.toml, log.json, train_curve.png)."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import torch

from sgpose_cli import devices
from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import dataset_obj_names
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.pipeline.common import StepContext, StepRun, resolve_objs
from sgpose_cli.pose import distributed
from sgpose_cli.pose.config import PoseConfig, pose_preset
from sgpose_cli.pose.data import background_sources, read_models_info
from sgpose_cli.figures import save_figure
from sgpose_cli.steps.atomic import atomic_write_text
from sgpose_cli.steps.config import resolve_checked, save_run_config, to_toml
from sgpose_cli.steps.engine import Unit


def dataset_classes(root: Path, objs: list[str]) -> list[int]:
    """The objects to train: the requested ones, or every object of models_info.json."""
    info, entries = read_models_info(root)
    have = sorted(entries)
    if not objs:
        return have
    ids = resolve_objs(objs, dataset_obj_names(io.BopDataset(root)))
    for o in ids:
        if o not in have:
            raise InvalidInputError(info, f"object {o} is not in the dataset (it has {have})")
    return ids


def curve_png(path: Path, log: list[dict], val: list[dict]) -> None:
    """Loss terms and the validation ADD-0.1d against iterations."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(12, 3.8))
    its = [r["it"] for r in log]
    for k in ("loss", "xyz", "mask", "region", "pm", "centroid", "z"):
        ax[0].plot(its, [r[k] for r in log], lw=1, label=k)
    ax[0].set_yscale("log")
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("loss terms (log scale)")
    ax[0].legend(fontsize=7)
    v = [r for r in val if r]
    ax[1].plot([r["it"] for r in v], [r["val_add01"] for r in v], "o-")
    ax[1].set_xlabel("iteration")
    ax[1].set_ylabel("ADD-0.1d, held-back synthetic")
    ax[1].set_ylim(0, 1)
    fig.tight_layout()
    save_figure(fig, path)


def busy_cores(window_s: float = 0.3) -> float:
    """How many cores other processes keep busy now: the non-idle share of /proc/stat's CPU
    time over window_s, while this process sleeps, times the core count (Linux); elsewhere the
    1-minute load average, which lags (it still counts a step that just ended)."""
    import os

    def sample() -> tuple[int, int]:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        idle = v[3] + (v[4] if len(v) > 4 else 0)            # idle + iowait
        return sum(v[:8]), idle
    try:
        t0, i0 = sample()
        time.sleep(window_s)
        t1, i1 = sample()
    except (OSError, ValueError, IndexError):
        return os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    return (os.cpu_count() or 1) * (1 - (i1 - i0) / max(1, t1 - t0))


def _size_threads(ctx: StepContext, want: int, busy: float | None = None) -> int:
    """Run torch on at most the cores other processes leave free: oversubscribed, a 2-thread
    run went from 0.1 to 3 s per iteration. Warns when it cuts; the config (and so resuming)
    is unchanged. busy: cores in use (default `busy_cores()`)."""
    import os

    import torch
    cores = os.cpu_count() or 1
    busy = busy_cores() if busy is None else busy
    free = max(1, int(cores - round(busy)))
    use = min(want, free)
    if use < want:
        ctx.log(f"train-pose: warning: {busy:.1f} of {cores} cores busy with other work: "
                f"running on {use} thread(s) instead of {want} (oversubscribed threads run "
                f"many times slower)")
    torch.set_num_threads(use)
    return use


RESIZE_EVERY = 250
"""Iterations between the re-checks of a run that started on fewer threads than it wants."""


def _regrow_threads(ctx: StepContext, want: int, use: int, busy: float | None = None) -> int:
    """The thread count of a run on use < want threads, raised to what the cores other
    processes leave free now (never lowered: a busy reading while this process's own loader
    processes fill their queue must not slow it further). Logs the change."""
    import os

    import torch
    busy = busy_cores() if busy is None else busy
    new = min(want, max(use, int((os.cpu_count() or 1) - round(busy))))
    if new > use:
        ctx.log(f"train-pose: {busy:.1f} cores busy with other work now: running on {new} "
                f"threads (was {use})")
        torch.set_num_threads(new)
    return new


def pose_config(ctx: StepContext, cli_values: dict, preset: str | None
                ) -> tuple[PoseConfig, torch.device]:
    """The config (CLI > env > toml > preset) and its device; without a preset, full on CUDA
    and lite elsewhere."""
    ws = ctx.workspace
    cfg = resolve_checked("train-pose", pose_preset(preset or "lite"), cli_values, ws, ctx.log)
    dev = devices.resolve_device(cfg.device)
    if preset is None and dev.type == "cuda":
        cfg = resolve_checked("train-pose", pose_preset("full"), cli_values, ws)
    return dataclasses.replace(cfg, device=str(dev)), dev    # the resolved device, as a value


def write_outputs(out: Path, tr, cfg: PoseConfig, classes: list[int],
                  bg_sources: set[tuple[int, int]]) -> dict:
    """A finished run's model.pt, config.toml, log.json and train_curve.png; its report.
    bg_sources: the real images train_pbr's backgrounds were cut from."""
    from sgpose_cli.pose.infer import save_model

    # real images trained on: train_real's, and those train_pbr's backgrounds were cut from
    save_model(out / "model.pt", tr.output_net(), cfg, classes, tr.models,
               {(i.scene, i.im_id) for i in tr.real} | bg_sources)
    atomic_write_text(out / "config.toml", to_toml("train-pose", dataclasses.asdict(cfg)))
    atomic_write_text(out / "log.json", json.dumps({"train": tr.log, "val": tr.val_log,
                                                    "classes": classes,
                                                    "instances": len(tr.syn),
                                                    "real_instances": len(tr.real)}))
    curve_png(out / "train_curve.png", tr.log, tr.val_log)
    photometric = {}
    if tr.photometric is not None:        # noise = "views": what the noise was drawn from
        atomic_write_text(out / "photometric.json", json.dumps(tr.photometric.summary()))
        photometric = {"photometric": str(out / "photometric.json")}
    last = tr.val_log[-1] if tr.val_log else {}
    return {"device": devices.describe(tr.dev), "ranks": distributed.world()[1],
            "iterations": tr.it,
            "train_minutes": round(tr.elapsed / 60, 2),
            "instances": len(tr.syn), "real_instances": len(tr.real),
            "final_loss": round(tr.log[-1]["loss"], 4), **photometric, **last}


def train(ctx: StepContext, root: Path, out: Path, cfg: PoseConfig, classes: list[int],
          dev: torch.device, bg_sources: set[tuple[int, int]]) -> dict:
    """Train (or resume) to the end; rank 0 writes the outputs and returns the report (the
    other ranks of a torchrun train beside it and return {})."""
    from sgpose_cli.pose.train import PoseTraining, ckpt_file

    main = distributed.is_main()
    # a forced run starts over, also past a broken checkpoint: no rank loads it, and rank 0
    # drops it only once the inputs have been read and checked (bad input loses nothing)
    tr = PoseTraining(root, out, cfg, classes, dev, resume=not ctx.force)
    if ctx.force and main:
        ckpt_file(out).unlink(missing_ok=True)
    want = max(1, cfg.threads // distributed.local_size())
    use = _size_threads(ctx, want)
    if not main:
        tr.train()
        distributed.finish()
        return {}
    if tr.set_aside:
        ctx.log(f"train-pose {root.name}: the checkpoint was of another config; kept as "
                f"{tr.set_aside}, training from iteration 0")
    if tr.resumed_at:
        ctx.log(f"train-pose {root.name}: resuming at iteration {tr.resumed_at}/"
                f"{cfg.iterations} from {tr.ckpt}")
    def progress(r: dict) -> None:
        nonlocal use
        if use < want and r["it"] % RESIZE_EVERY == 0:    # started beside other work
            use = _regrow_threads(ctx, want, use)
        ctx.progress(f"train-pose {root.name}", r["it"], cfg.iterations, f"loss {r['loss']:.3f}")
    tr.train(progress)
    distributed.finish()
    return write_outputs(out, tr, cfg, classes, bg_sources)


def run_train_pose(ctx: StepContext, dataset: Path, objs: list[str], cli_values: dict,
                   preset: str | None = "lite") -> StepRun:
    """Train the pose network on an exported dataset (config: `pose_config`); under torchrun
    every rank trains and rank 0 alone writes the files and the done-marker."""
    ws, root = ctx.workspace, Path(dataset)
    cfg, dev = pose_config(ctx, cli_values, preset)
    if not root.is_dir():
        raise InvalidInputError(root, "the dataset folder is missing")
    classes = dataset_classes(root, objs)
    out = ws / "pose" / root.name
    bg_sources = background_sources(root)     # read (and checked) before any training
    run = lambda: train(ctx, root, out, cfg, classes, dev, bg_sources)  # noqa: E731
    inputs = [root / "models" / "models_info.json"] + sorted(root.glob("train_*/*/scene_gt.json"))
    from sgpose_cli.pose.train import hashed_config
    unit = Unit(root.name, {**hashed_config(cfg),
                            "dataset": str(root.resolve()), "classes": classes}, inputs,
                [out / "model.pt"], run, seed=cfg.seed)
    eng = ctx.engine("train-pose")
    if not distributed.is_main():     # another rank: train beside rank 0, write nothing
        if not ctx.dry_run and (ctx.force or eng.check(unit)[0] != "done"):
            run()
        return StepRun([], {})
    results = eng.run([unit])
    if not ctx.dry_run:
        save_run_config(ws, "train-pose", cfg)
    return StepRun(results, {"model": str(out / "model.pt")})
