"""Devices and data-parallel training, checked on the CPU: --device resolution and its errors,
device kept out of the hashes (a checkpoint resumes under another device setting), loader
processes that give the thread loader's losses, and torchrun DDP (gloo, 2 ranks at batch B/2)
that gives one process's losses and weights at batch B."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from sgpose_cli import devices
from sgpose_cli.errors import UsageError
from sgpose_cli.pose.config import pose_preset
from sgpose_cli.pose.train import PoseTraining, config_hash


def test_device_resolution(monkeypatch):
    monkeypatch.delenv(devices.ENV, raising=False)
    assert devices.resolve_device("cpu") == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert devices.resolve_device(None) == torch.device("cpu")        # auto
    assert devices.resolve_device("AUTO") == torch.device("cpu")
    for bad in ("gpu", "cuda:x", "cuda:-1", "tpu"):
        with pytest.raises(UsageError, match="expected auto, cpu, cuda or cuda:N"):
            devices.resolve_device(bad)
    with pytest.raises(UsageError) as e:
        devices.resolve_device("cuda:1")
    assert "--device cuda:1" in str(e.value) and torch.__version__ in str(e.value)
    monkeypatch.setenv(devices.ENV, "cuda")
    with pytest.raises(UsageError):
        devices.resolve_device("")                                    # $SGPOSE_DEVICE
    assert devices.resolve_device("cpu") == torch.device("cpu")       # the option wins
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    monkeypatch.setenv(devices.ENV, "auto")
    assert devices.resolve_device(None) == torch.device("cuda")
    assert devices.resolve_device("cuda:0") == torch.device("cuda", 0)
    with pytest.raises(UsageError, match="has 1 CUDA device"):
        devices.resolve_device("cuda:1")


def test_cuda_without_cuda_is_a_usage_error(run_cli, example_export, tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    ws = tmp_path / "ws"
    res = run_cli("-w", ws, "train-pose", "--dataset", example_export / "bop/example",
                  "--preset", "tiny", "--device", "cuda")
    assert res.code == 2 and "--device cuda" in res.err and "Traceback" not in res.err
    assert not (ws / "pose").exists()
    shutil.copytree(example_export, ws, dirs_exist_ok=True)
    monkeypatch.setenv(devices.ENV, "cuda")
    for args in (["reconstruct", "--obj", "mug", "--iterations", "5", "--force"],
                 ["eval", "--dataset", ws / "example", "--model", ws / "pose/none",
                  "--oracle-boxes"]):
        res = run_cli("-w", ws, *args)
        assert res.code == 2 and "--device cuda" in res.err, (args, res.err)


def _cfg(**kw):
    return replace(pose_preset("tiny"), bg_prob=0.5, colour_prob=0.8, **kw)


def test_device_is_not_hashed_and_a_checkpoint_resumes_under_another_setting(
        run_cli, example_export, tmp_path, monkeypatch):
    assert config_hash(_cfg(device="cpu"), [1]) == config_hash(_cfg(device="cuda:0"), [1])
    ws = tmp_path / "ws"
    shutil.copytree(example_export, ws)
    args = ["-w", ws, "train-pose", "--dataset", ws / "bop/example", "--preset", "tiny",
            "--json"]
    res = run_cli(*args, "--iterations", "10", "--device", "cpu")
    assert res.code == 0, res.err
    assert res.json()["units"][0]["device"] == "cpu"
    assert 'device = "cpu"' in (ws / "pose/example/config.toml").read_text()
    monkeypatch.setenv(devices.ENV, "auto")        # another setting: same run, up to date
    res = run_cli(*args, "--iterations", "10")
    assert res.json()["units"][0]["status"] == "skipped", res.out
    res = run_cli(*args, "--iterations", "10", "--device", "auto", "--dry-run")
    assert res.json()["units"][0]["status"] == "skipped"


def test_a_later_key_at_its_neutral_value_is_not_hashed():
    import dataclasses
    import hashlib
    import json

    from sgpose_cli.pose.config import NEUTRAL

    cfg = _cfg(device="cpu")
    before = {k: v for k, v in devices.hashed(dataclasses.asdict(cfg)).items()
              if k not in NEUTRAL}         # the config as it was before those keys existed
    blob = json.dumps([before, [1]], sort_keys=True, default=str)
    assert config_hash(cfg, [1]) == hashlib.sha256(blob.encode()).hexdigest()[:16]
    assert "ema_decay" not in devices.hashed(dataclasses.asdict(cfg), NEUTRAL)
    assert devices.hashed(dataclasses.asdict(_cfg(ema_decay=0.99)), NEUTRAL)["ema_decay"] == 0.99
    assert config_hash(_cfg(ema_decay=0.99), [1]) != config_hash(cfg, [1])


def test_loader_processes_give_the_thread_loaders_losses(example_export, tmp_path):
    root = example_export / "bop/example"
    a = PoseTraining(root, tmp_path / "a", _cfg(iterations=6), [1, 2])
    a.train()
    b = PoseTraining(root, tmp_path / "b", _cfg(iterations=6, loader_workers=2), [1, 2])
    b.train()
    assert [r["loss"] for r in a.log] == [r["loss"] for r in b.log]


def _torchrun(ranks: int, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
           f"--nproc_per_node={ranks}", *args]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)


def _gloo() -> None:
    if not torch.distributed.is_available() or not torch.distributed.is_gloo_available():
        pytest.skip("this torch build has no gloo backend")


def test_two_ranks_at_half_batch_give_one_ranks_gradients(example_export, tmp_path):
    _gloo()
    script = str(Path(__file__).with_name("ddp_grads.py"))
    got = {}
    for ranks in (1, 2):
        out = tmp_path / f"g{ranks}.pt"
        p = _torchrun(ranks, script, str(example_export / "bop/example"),
                      str(tmp_path / f"w{ranks}"), str(out))
        assert p.returncode == 0, p.stderr[-3000:]
        got[ranks] = torch.load(out, weights_only=True)
    assert got[2]["loss"] == pytest.approx(got[1]["loss"], rel=1e-5)
    g1, g2 = got[1]["grads"], got[2]["grads"]
    assert g1.keys() == g2.keys() and len(g1) > 20
    for k in g1:
        scale = g1[k].abs().max().item()
        assert (g1[k] - g2[k]).abs().max().item() <= 1e-4 * scale + 1e-7, k


def test_torchrun_train_pose_logs_one_process_losses(example_export, tmp_path):
    _gloo()
    logs = {}
    for ranks in (1, 2):
        ws = tmp_path / f"r{ranks}"
        shutil.copytree(example_export, ws)
        p = _torchrun(ranks, "-m", "sgpose_cli", "-q", "-w", str(ws), "train-pose",
                      "--dataset", str(ws / "bop/example"), "--preset", "tiny",
                      "--iterations", "8", "--device", "cpu")
        assert p.returncode == 0, p.stderr[-3000:]
        logs[ranks] = json.loads((ws / "pose/example/log.json").read_text())["train"]
        assert (ws / "pose/example/model.pt").is_file()
        assert len(list((ws / ".sgpose/steps/train-pose").glob("*.done.json"))) == 1
    assert len(logs[1]) == len(logs[2]) == 8
    for a, b in zip(logs[1], logs[2]):       # batch 4 in one process == 2 x 2 under DDP
        for k in ("loss", "xyz", "region", "mask", "pm", "z"):
            assert b[k] == pytest.approx(a[k], rel=1e-4, abs=1e-6), (a["it"], k)


def test_reconstruction_on_the_torch_rasterizer_matches_the_numba_path(example_root, tmp_path):
    """The code path of `reconstruct --device cuda` (torch rasterizer, passes on the CPU copy),
    run on the CPU against the default numba path: the same losses, then close scores."""
    from sgpose_cli.cli.main import main
    from sgpose_cli.recon.config import recon_config
    from sgpose_cli.recon.data import load_view
    from sgpose_cli.recon.report import heldout_scores
    from sgpose_cli.recon.run import heldout_records
    from sgpose_cli.recon.trainer import Trainer
    ws = tmp_path / "ws"
    assert main(["-q", "-w", str(ws), "select-views", "--dataset", str(example_root), "--obj",
                 "mug", "--n", "6", "--min-visib", "0.6"]) == 0
    doc = json.loads((ws / "views/obj_000001/views.json").read_text())
    views = [load_view(Path(doc["dataset"]), r, 32, 0.15) for r in doc["selected"]]
    held = [load_view(Path(doc["dataset"]), r, 32, 0.15) for r in heldout_records(doc)][:4]
    cfg = recon_config(iterations=120, resolution=32, checkpoint_every=10 ** 6,
                       densify_every=40)
    runs = {}
    for backend in ("numba", "torch"):
        tr = Trainer(views, cfg, device="cpu", backend=backend)
        tr.train()
        runs[backend] = (tr.log, heldout_scores(tr.model, tr.degree(), held), tr)
    (la, sa, _), (lb, sb, tb) = runs["numba"], runs["torch"]
    for a, b in zip(la[:3], lb[:3]):
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-3), (a, b)
    assert any(e["event"] == "densify" for e in tb.events)
    assert sb["heldout_psnr"] == pytest.approx(sa["heldout_psnr"], abs=0.5), (sa, sb)
    assert sb["heldout_mask_iou"] == pytest.approx(sa["heldout_mask_iou"], abs=0.03)
    assert tb.model.p["means"].device.type == "cpu"


def test_fused_adamw_follows_the_per_tensor_loop(example_export, tmp_path):
    """The fused AdamW of training against torch's per-tensor one on a tiny run: the same
    losses within float tolerance."""
    root = example_export / "bop/example"
    a = PoseTraining(root, tmp_path / "a", _cfg(iterations=8), [1, 2])
    a.train()
    b = PoseTraining(root, tmp_path / "b", _cfg(iterations=8), [1, 2])
    b.opt = torch.optim.AdamW(b.net.parameters(), lr=b.cfg.lr, weight_decay=b.cfg.weight_decay,
                              foreach=False)
    b.train()
    for x, y in zip(a.log, b.log):
        assert y["loss"] == pytest.approx(x["loss"], rel=1e-4), (x["it"], x["loss"], y["loss"])


def test_a_run_started_beside_other_work_takes_its_threads_back(run_cli, example_export,
                                                                 tmp_path, monkeypatch):
    """train-pose sizes its threads to the free cores at the start, and a run that got fewer
    than it wants re-checks every RESIZE_EVERY iterations and grows back when they are free."""
    from sgpose_cli.pipeline import train_pose
    ws = tmp_path / "ws"
    shutil.copytree(example_export, ws)
    readings = iter([1.4] + [0.1] * 100)        # busy at the start, free from the first re-check
    monkeypatch.setattr(train_pose, "busy_cores", lambda *a: next(readings))
    monkeypatch.setattr(train_pose, "RESIZE_EVERY", 3)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    try:
        res = run_cli("-w", ws, "train-pose", "--dataset", ws / "bop/example", "--preset",
                      "tiny", "--iterations", "7")         # tiny: 2 threads
        assert res.code == 0, res.err
        assert "running on 1 thread(s) instead of 2" in res.err, res.err
        assert "running on 2 threads (was 1)" in res.err, res.err
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(2)
