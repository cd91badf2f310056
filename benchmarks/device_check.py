"""One check of the CUDA paths on a GPU machine (torch with CUDA, no network), under 8 minutes:
reconstruct on the example with --device cuda against --device cpu (held-out PSNR and mask
IoU close, wall time), train-pose `full` for a few hundred iterations on CUDA (iterations per
second; lite on the CPU beside it), eval --model on both devices (ms per instance, the same
scores), then one table. Exit 1 when the CUDA and CPU results disagree.

Run: python benchmarks/device_check.py [--iterations 300] [--recon-iterations 600]
     [--workdir DIR]   (--device cpu runs the same flow without a GPU: a smoke test of it)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def sg(ws: Path, *args: str) -> tuple[float, dict]:
    """Run `sgpose -q -w WS ARGS --json`; (wall seconds, its JSON document)."""
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "sgpose_cli", "-q", "-w", str(ws), *args,
                        "--json"], capture_output=True, text=True, cwd=REPO)
    if p.returncode != 0:
        sys.exit(f"sgpose {' '.join(args)} failed ({p.returncode}): {p.stderr[-1500:]}")
    return time.perf_counter() - t0, json.loads(p.stdout.strip().splitlines()[-1])


def unit(doc: dict) -> dict:
    return doc["units"][0] if doc.get("units") else doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=300, help="train-pose full iterations")
    ap.add_argument("--recon-iterations", type=int, default=600)
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--device", default="cuda", help="the device under test")
    a = ap.parse_args()
    import torch
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        sys.exit(f"no CUDA device: torch {torch.__version__} (CUDA {torch.version.cuda})")
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    print(f"torch {torch.__version__}, CUDA {torch.version.cuda}, {gpu}", flush=True)
    root = a.workdir or Path(tempfile.mkdtemp(prefix="device_check_"))
    rows, ok = [], True
    ws = root / "ws"
    sg(ws, "make-example", "--n", "30")
    sg(ws, "select-views", "--dataset", str(ws / "example"), "--obj", "1,2", "--n", "10",
       "--min-visib", "0.6")
    rec = {}
    cuda = a.device
    for dev in ("cpu", cuda):
        t, doc = sg(ws, "reconstruct", "--obj", "1", "--iterations", str(a.recon_iterations),
                    "--resolution", "96", "--device", dev, "--force")
        rec[dev] = unit(doc)
        rows.append((f"reconstruct mug, {a.recon_iterations} its", dev, f"{t:.0f} s",
                     f"PSNR {rec[dev]['heldout_psnr']:.2f}, IoU "
                     f"{rec[dev]['heldout_mask_iou']:.3f}"))
    ok &= abs(rec["cpu"]["heldout_psnr"] - rec[cuda]["heldout_psnr"]) < 1.0
    ok &= abs(rec["cpu"]["heldout_mask_iou"] - rec[cuda]["heldout_mask_iou"]) < 0.03
    sg(ws, "reconstruct", "--obj", "2", "--iterations", str(a.recon_iterations),
       "--resolution", "96", "--device", cuda)
    sg(ws, "render-occluded", "--obj", "1,2", "--n", "60", "--chunk-size", "20")
    sg(ws, "export-bop", "--include-real")
    ds = str(ws / "bop/example")
    # full last: the eval below scores the model it writes
    for preset, dev, its in (("lite", "cpu", 30), ("full", cuda, a.iterations)):
        t, doc = sg(ws, "train-pose", "--dataset", ds, "--preset", preset, "--iterations",
                    str(its), "--device", dev, "--force")
        u = unit(doc)
        rows.append((f"train-pose {preset}, {its} its", u["device"],
                     f"{its / (60 * u['train_minutes']):.2f} it/s", f"loss {u['final_loss']}"))
    scores = {}
    for dev in ("cpu", cuda):
        t, doc = sg(ws, "eval", "--dataset", str(ws / "example"), "--model",
                    str(ws / "pose/example"), "--oracle-boxes", "--device", dev, "--force")
        sm = doc["summary"]
        scores[dev] = {k: round(float(sm[k]), 3) for k in ("add_s_0.1d", "proj_5px") if k in sm}
        rows.append(("eval --model (full)", doc.get("device", dev),
                     f"{doc['ms_per_instance']} ms/inst", json.dumps(scores[dev])))
    ok &= all(abs(scores["cpu"][k] - scores[cuda].get(k, -1)) <= 0.05 for k in scores["cpu"])
    print("\n| stage | device | speed | result |\n|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(str(x) for x in r) + " |")
    print(f"\n{cuda} and cpu agree: {bool(ok)}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
