"""train-pose speed: iterations per second of `PoseTraining.train` (lite by default), this tree
against a baseline revision checked out beside it (`git worktree`), on the same export, in the
same run, alternating old / new (the whole run, and its steady state: the iterations after the
first quarter, when the loader processes run and the decoded windows are cached); and how
far their loss curves are apart (the same seed, so
equal code gives equal curves). Also the split of one step (loading, forward, loss, backward,
optimiser) for the new code, and the share of CPU time the hypervisor took (steal) while the
runs went: where it is high, compare rounds, not single runs. Last, the step's ceiling: the
floating-point work of one step (torch's FlopCounterMode over the network's forward and
backward), the rate the step reaches, and this machine's rate on a plain float32 matrix
product (2 threads, measured just after): how far a faster step at the same work could go.
A third row trains this tree with `ema_decay` 0.9998 (the weights' moving average, updated
every step; its loss curve must be this tree's; the step split below also times one
update alone, the steadier reading of its cost). On a CPU with native bf16
(`devices.cpu_native_bf16`) a fourth row trains this tree with `cpu_bf16` (bf16 autocast of
the forward pass), its loss curve compared with the baseline's.

Data: an export of the example dataset's two objects (made first), or `--dataset DIR`.
Run: .venv/bin/python benchmarks/bench_train.py [--baseline REV] [--iterations 120]
     [--repeats 2] [--preset lite] [--dataset WS/bop/NAME]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import REPO, cpu_ticks, steal_share

BASELINE = "978a3c2"   # before the loader windows, fused AdamW and float32 colour augmentation

CHILD = r"""
import json, sys, tempfile, time
from dataclasses import replace
from pathlib import Path
import torch
from sgpose_cli.pose.config import pose_preset
from sgpose_cli.pose.train import PoseTraining
root, preset, n = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
cfg = replace(pose_preset(preset), iterations=n, val_every=10 ** 6, checkpoint_every=10 ** 6,
              **json.loads(sys.argv[4]))
tr = PoseTraining(root, Path(tempfile.mkdtemp()), cfg, json.loads(sys.argv[5]))
torch.set_num_threads(cfg.threads)
t = time.perf_counter()
tr.train()
import sgpose_cli
k = n // 4                  # steady state: after the loader's start and its first reads
steady = (tr.log[-1]["time_s"] - (tr.log[k - 1]["time_s"] if k else 0.0)) / (n - k)
print(json.dumps({"s_per_it": (time.perf_counter() - t) / n, "steady_s_per_it": steady,
                  "file": sgpose_cli.__file__, "loss": [r["loss"] for r in tr.log]}))
"""


def export(ws: Path) -> Path:
    def sg(*args: str) -> None:
        p = subprocess.run([sys.executable, "-m", "sgpose_cli", "-q", "-w", str(ws), *args],
                           capture_output=True, text=True, cwd=REPO)
        assert p.returncode == 0, p.stderr[-2000:]
    sg("make-example", "--n", "30")
    sg("select-views", "--dataset", str(ws / "example"), "--obj", "1,2", "--n", "10",
       "--min-visib", "0.6")
    sg("reconstruct", "--obj", "1,2", "--iterations", "600", "--resolution", "96")
    sg("render-occluded", "--obj", "1,2", "--n", "120", "--chunk-size", "40")
    sg("export-bop", "--include-real")
    return ws / "bop" / "example"


def object_ids(dataset: Path) -> list[int]:
    """The object ids of a BOP dataset: the keys of its models/models_info.json."""
    return sorted(int(k) for k in json.loads((dataset / "models" / "models_info.json").read_text()))


def run(tree: Path, dataset: Path, preset: str, n: int, values: dict | None = None) -> dict:
    """One training run of tree's code, with values replaced in the preset's config."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    ticks = cpu_ticks()
    p = subprocess.run([sys.executable, "-c", CHILD, str(dataset), preset, str(n),
                        json.dumps(values or {}), json.dumps(object_ids(dataset))],
                       capture_output=True, text=True, env=env, cwd=tree)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert Path(out["file"]).resolve().is_relative_to(tree.resolve()), out["file"]
    out["steal"] = steal_share(ticks, cpu_ticks())
    return out


def step_split(dataset: Path, preset: str) -> dict:
    """ms of each part of one step of this tree's code (after 3 warm-up steps)."""
    import time
    from dataclasses import replace

    import torch

    from sgpose_cli.pose.config import pose_preset
    from sgpose_cli.pose.train import PoseTraining, averaged
    cfg = replace(pose_preset(preset), iterations=20)
    tr = PoseTraining(dataset, Path(tempfile.mkdtemp()), cfg, object_ids(dataset))
    torch.set_num_threads(cfg.threads)
    t = time.perf_counter()
    batches = [tr.load_batch(i) for i in range(1, 9)]
    load = (time.perf_counter() - t) / 8
    t = time.perf_counter()
    batches = [tr.load_batch(i) for i in range(1, 9)]      # the same instances, cached now
    warm = (time.perf_counter() - t) / 8
    for i in range(3):
        tr.step(i + 1, batches[i])
    t = time.perf_counter()
    for i in range(5):
        tr.step(i + 4, batches[i + 3])
    step_ms = 1000 * (time.perf_counter() - t) / 5
    ema = averaged(tr.net, 0.9998)          # what ema_decay adds to a step: one update
    ema.update_parameters(tr.net)
    t = time.perf_counter()
    for _ in range(5):
        ema.update_parameters(tr.net)
    ema_ms = 1000 * (time.perf_counter() - t) / 5
    return {"load_ms": 1000 * load, "warm_ms": 1000 * warm, "step_ms": step_ms, "ema_ms": ema_ms,
            **step_ceiling(tr, batches[0], step_ms)}


def step_ceiling(tr, batch, step_ms: float) -> dict:
    """GFLOP of one step's forward + backward (convolutions, products), the step's GFLOP/s,
    and the GFLOP/s of a 1024^3 float32 matrix product on the same threads (best of 3 x 5)."""
    import time

    import torch
    from torch.utils.flop_counter import FlopCounterMode
    with FlopCounterMode(display=False) as fc:
        tr.step(9, batch)
    gflop = fc.get_total_flops() / 1e9
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    a @ b
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(5):
            a @ b
        best = min(best, (time.perf_counter() - t) / 5)
    return {"gflop": gflop, "step_gflops": gflop / (step_ms / 1000),
            "gemm_gflops": 2 * 1024 ** 3 / best / 1e9}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--iterations", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--preset", default="lite")
    ap.add_argument("--dataset", type=Path, default=None)
    a = ap.parse_args()
    from sgpose_cli.devices import cpu_native_bf16
    bf16 = cpu_native_bf16()           # the cpu_bf16 row only where the CPU has bf16 itself
    tmp = Path(tempfile.mkdtemp(prefix="bench_train_"))
    dataset = a.dataset or export(tmp / "ws")
    old = tmp / "baseline"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-q", str(old),
                    a.baseline], check=True)
    try:
        # this tree's rows: the defaults, then options that cost or save time per step
        rows = {"this tree": {}, "this tree, ema_decay 0.9998": {"ema_decay": 0.9998},
                **({"this tree, cpu_bf16": {"cpu_bf16": True}} if bf16 else {})}
        res: dict[str, list] = {"baseline": [], **{k: [] for k in rows}}
        for _ in range(a.repeats):
            res["baseline"].append(run(old, dataset, a.preset, a.iterations))
            for k, values in rows.items():
                res[k].append(run(REPO, dataset, a.preset, a.iterations, values))
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(old)])
    base = min(r["s_per_it"] for r in res["baseline"])
    print(f"train-pose {a.preset}, {a.iterations} iterations from scratch, best of "
          f"{a.repeats}, {os.cpu_count()} cores; baseline {a.baseline}:")
    steady0 = min(r["steady_s_per_it"] for r in res["baseline"])
    print("| code | ms / iteration | iterations / s | speed-up | steady ms / iteration | "
          "steady speed-up |\n|---|---|---|---|---|---|")
    for k, rs in res.items():
        s = min(r["s_per_it"] for r in rs)
        st = min(r["steady_s_per_it"] for r in rs)
        print(f"| {k} | {1000 * s:.0f} | {1 / s:.2f} | {base / s:.2f}x | {1000 * st:.0f} | "
              f"{steady0 / st:.2f}x |")
    steal = [100 * r["steal"] for rs in res.values() for r in rs]
    print(f"host steal (CPU time the hypervisor took) during the runs: {min(steal):.0f}-"
          f"{max(steal):.0f} %: at more than a few %, runs of the same code differ by 10-20 %")
    for k in list(res)[1:]:
        la, lb = res["baseline"][0]["loss"], res[k][0]["loss"]
        diff = max(abs(x - y) / abs(x) for x, y in zip(la, lb))
        print(f"loss curves, baseline / {k}: max relative difference {diff:.1e} over {len(la)} "
              f"iterations (first {la[0]:.6f} / {lb[0]:.6f}, last {la[-1]:.6f} / {lb[-1]:.6f})")
    if not bf16:
        print("cpu_bf16: not measured (this CPU has no avx512_bf16 or amx_bf16)")
    sp = step_split(dataset, a.preset)
    print(f"this tree, one step: batch loading {sp['load_ms']:.0f} ms on one thread "
          f"({sp['warm_ms']:.0f} ms from cached windows), "
          f"forward + loss + backward + AdamW {sp['step_ms']:.0f} ms on "
          f"{__import__('torch').get_num_threads()} threads; the weights' moving average "
          f"(ema_decay) {sp['ema_ms']:.1f} ms more per step")
    print(f"ceiling: {sp['gflop']:.1f} GFLOP per step (forward + backward), {sp['step_gflops']:.0f}"
          f" GFLOP/s in the step against {sp['gemm_gflops']:.0f} GFLOP/s of a float32 1024^3 "
          f"matrix product on the same threads ({sp['step_gflops'] / sp['gemm_gflops']:.0%})")


if __name__ == "__main__":
    main()
