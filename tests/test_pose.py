"""train-pose and eval --model on an export of the example: the loss falls, a checkpoint
resumes to the same next loss, the written CSV scores as eval --results scores it."""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch

from sgpose_cli import devices
from sgpose_cli.errors import UsageError
from sgpose_cli.pose.config import pose_preset
from sgpose_cli.pose.train import PoseTraining


def _cfg(**kw):
    return replace(pose_preset("tiny"), bg_prob=0.0, colour_prob=0.0, **kw)


def test_tiny_training_lowers_the_loss(example_export, tmp_path):
    tr = PoseTraining(example_export / "bop/example", tmp_path / "p", _cfg(iterations=40,
                                                                           lr=3e-3), [1, 2])
    assert len(tr.syn) > 10 and len(tr.real) > 0
    tr.train()
    first = np.mean([r["loss"] for r in tr.log[:5]])
    last = np.mean([r["loss"] for r in tr.log[-5:]])
    assert last < 0.7 * first, (first, last)
    assert tr.val_log and "val_add01" in tr.val_log[-1]


def test_checkpoint_resumes_to_the_same_next_loss(example_export, tmp_path):
    cfg = _cfg(iterations=12, checkpoint_every=5)
    ref = PoseTraining(example_export / "bop/example", tmp_path / "a", cfg, [1, 2])
    ref.train()

    class Stop(Exception):
        pass

    def stop(rec):
        if rec["it"] == 11:
            raise Stop
    t1 = PoseTraining(example_export / "bop/example", tmp_path / "b", cfg, [1, 2])
    with pytest.raises(Stop):
        t1.train(stop)
    t2 = PoseTraining(example_export / "bop/example", tmp_path / "b", cfg, [1, 2])
    assert t2.resumed_at == 10
    t2.train()
    assert [r["loss"] for r in t2.log] == [r["loss"] for r in ref.log]


def test_the_weights_moving_average_is_its_reference_and_resumes(example_export, tmp_path):
    from sgpose_cli.pipeline.train_pose import write_outputs
    from sgpose_cli.pose.infer import load_model
    from sgpose_cli.pose.train import ema_decay_at

    root = example_export / "bop/example"
    plain = PoseTraining(root, tmp_path / "plain", _cfg(iterations=12), [1, 2])
    plain.train()
    cfg = _cfg(iterations=12, checkpoint_every=5, ema_decay=0.6)
    snaps = []
    tr = PoseTraining(root, tmp_path / "ema", cfg, [1, 2])
    tr.train(lambda rec: snaps.append([p.detach().double().clone()
                                       for p in tr.net.parameters()]))
    # the average is a shadow: the training itself is the plain run's
    assert [r["loss"] for r in tr.log] == [r["loss"] for r in plain.log]
    ref = [p.clone() for p in snaps[0]]
    for n, cur in enumerate(snaps[1:], start=1):
        d = ema_decay_at(n, 0.6)
        ref = [d * a + (1 - d) * c for a, c in zip(ref, cur)]
    out = list(tr.output_net().parameters())
    assert tr.output_net() is not tr.net
    for a, r in zip(out, ref):
        assert torch.allclose(a.detach().double(), r, atol=1e-6)
    assert max(float((a - b).detach().abs().max())
               for a, b in zip(out, tr.net.parameters())) > 1e-4
    assert ema_decay_at(1, 0.6) == pytest.approx(2 / 11) and ema_decay_at(10 ** 6, 0.6) == 0.6

    class Stop(Exception):
        pass

    def stop(rec):
        if rec["it"] == 11:
            raise Stop
    t1 = PoseTraining(root, tmp_path / "b", cfg, [1, 2])
    with pytest.raises(Stop):
        t1.train(stop)
    t2 = PoseTraining(root, tmp_path / "b", cfg, [1, 2])
    assert t2.resumed_at == 10
    t2.train()
    for a, b in zip(t2.output_net().parameters(), out):
        assert torch.equal(a, b)
    # model.pt takes the average
    write_outputs(tmp_path / "ema", tr, cfg, [1, 2], set())
    saved = load_model(tmp_path / "ema/model.pt").net.state_dict()
    for k, v in tr.output_net().state_dict().items():
        assert torch.equal(saved[k], v), k


def test_a_checkpoint_of_another_config_is_kept_aside(example_export, tmp_path):
    root = example_export / "bop/example"
    PoseTraining(root, tmp_path / "c", _cfg(iterations=5, checkpoint_every=5), [1, 2]).train()
    ckpt = tmp_path / "c/ckpt/last.pt"
    old = ckpt.read_bytes()
    tr = PoseTraining(root, tmp_path / "c", _cfg(iterations=6, checkpoint_every=5), [1, 2])
    assert tr.resumed_at == 0 and tr.set_aside is not None and not ckpt.exists()
    assert tr.set_aside.parent == ckpt.parent and tr.set_aside.read_bytes() == old
    tr.train()
    assert ckpt.is_file() and tr.set_aside.read_bytes() == old      # the new run's own save


def test_eval_model_csv_scores_as_eval_results(run_cli, example_export, example_root,
                                               tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(example_export, ws, ignore=shutil.ignore_patterns("pose"))
    res = run_cli("-w", ws, "train-pose", "--dataset", ws / "bop/example", "--preset", "tiny",
                  "--iterations", "4")
    assert res.code == 0, res.err
    assert (ws / "pose/example/train_curve.png").is_file()
    ev = run_cli("-w", ws, "eval", "--dataset", example_root, "--model", ws / "pose/example",
                 "--oracle-boxes", "--json")
    assert ev.code == 0, ev.err
    doc = ev.json()
    assert doc["boxes"].startswith("oracle") and doc["excluded_reconstruction_views"] > 0
    assert doc["instances"] > 0 and doc["ms_per_instance"] > 0
    again = run_cli("-w", ws, "eval", "--dataset", example_root, "--results", doc["results"],
                    "--targets", doc["targets"], "--out", tmp_path / "e2", "--json")
    assert again.code == 0, again.err
    assert again.json()["summary"] == doc["summary"]
    csv_rows = len(open(doc["results"]).read().strip().splitlines()) - 1
    assert csv_rows == doc["instances"]
    targets = json.loads(open(doc["targets"]).read())
    views = json.loads((ws / "views/obj_000001/views.json").read_text())
    used = {r["im_id"] for r in views["selected"]}
    assert not any(t["obj_id"] == 1 and t["im_id"] in used for t in targets)
    # a model that trained on a real image: no object is scored on it
    st = torch.load(ws / "pose/example/model.pt")       # plain torch opens it (weights_only)
    assert {tuple(x) for x in st["real_images"]} == _train_real_images(ws / "bop/example")
    first = (targets[0]["scene_id"], targets[0]["im_id"])
    st["real_images"] = sorted(set(map(tuple, st["real_images"])) | {first})
    (tmp_path / "m").mkdir()
    torch.save(st, tmp_path / "m/model.pt")
    r = run_cli("-w", ws, "eval", "--dataset", example_root, "--model", tmp_path / "m",
                "--oracle-boxes", "--out", tmp_path / "e4", "--json")
    assert r.code == 0, r.err
    n_first = sum((t["scene_id"], t["im_id"]) == first for t in targets)
    assert r.json()["excluded_real_training_images"] >= n_first > 0
    kept = json.loads(open(r.json()["targets"]).read())
    assert not any((t["scene_id"], t["im_id"]) == first for t in kept)
    assert len(kept) == len(targets) - n_first
    # fitted to the boxes with the workspace's object Gaussians (its views calibrate them)
    r = run_cli("-w", ws, "eval", "--dataset", example_root, "--model", ws / "pose/example",
                "--oracle-boxes", "--box-fit", "--out", tmp_path / "e5", "--json")
    assert r.code == 0, r.err
    bf = r.json()["box_fit"]
    assert "-boxfit_" in r.json()["results"] and set(bf["depth_scale"]) == {"1", "2"}
    assert 0 <= bf["fitted"] <= r.json()["instances"]
    assert all(0.8 < v < 1.25 for v in bf["depth_scale"].values())
    assert doc["box_fit"] is None
    r = run_cli("-w", ws, "eval", "--dataset", example_root, "--results", doc["results"],
                "--box-fit")
    assert r.code == 2 and "--box-fit goes with --model" in r.err
    # test-time augmentation: named in the method, the same instances, other poses
    r = run_cli("-w", ws, "eval", "--dataset", example_root, "--model", ws / "pose/example",
                "--oracle-boxes", "--tta", "--out", tmp_path / "e6", "--json")
    assert r.code == 0, r.err
    assert "-patch-pnp-tta_" in r.json()["results"] and r.json()["tta"] and not doc["tta"]
    plain, tta = _poses(doc["results"]), _poses(r.json()["results"])
    assert [p[:3] for p in tta] == [p[:3] for p in plain] and tta != plain
    # the score is the plain ROI's mask read in a batch of 27: the same to float rounding
    np.testing.assert_allclose([float(p[3]) for p in tta], [float(p[3]) for p in plain],
                               atol=1e-5)
    for bad_args in (["--model", ws / "pose/example", "--oracle-boxes", "--solver", "ransac"],
                     ["--results", doc["results"]]):
        r = run_cli("-w", ws, "eval", "--dataset", example_root, *bad_args, "--tta")
        assert r.code == 2 and "--tta goes with" in r.err, r.err
    for solver in ("ransac",):
        r = run_cli("-w", ws, "eval", "--dataset", example_root, "--model", ws / "pose/example",
                    "--oracle-boxes", "--solver", solver, "--out", tmp_path / "e3", "--json")
        assert r.code == 0, r.err
    # detection files in both formats holding the GT visible boxes give the oracle's poses
    coco, gdrn = [], {}
    for sd in sorted((example_root / "test").iterdir()):
        gt = json.loads((sd / "scene_gt.json").read_text())
        info = json.loads((sd / "scene_gt_info.json").read_text())
        for im, insts in gt.items():
            for g, e in zip(insts, info[im]):
                coco.append({"scene_id": int(sd.name), "image_id": int(im), "score": 1.0,
                             "category_id": g["obj_id"], "bbox": e["bbox_visib"], "time": 0})
                gdrn.setdefault(f"{int(sd.name)}/{int(im)}", []).append(
                    {"obj_id": g["obj_id"], "bbox_est": e["bbox_visib"], "score": 1.0})
    oracle = _poses(doc["results"])

    def eval_dets(name: str, dets: list | dict):
        f = tmp_path / f"{name}.json"
        f.write_text(json.dumps(dets))
        return f, run_cli("-w", ws, "eval", "--dataset", example_root, "--model",
                          ws / "pose/example", "--detections", f, "--out", tmp_path / name,
                          "--json")
    for k, dets in enumerate((coco, gdrn)):
        f, r = eval_dets(f"dets{k}", dets)
        assert r.code == 0, r.err
        assert r.json()["boxes"] == str(f) and _poses(r.json()["results"]) == oracle
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"scene_id": 1, "bbox": [0, 0, 4, 4]}]))
    r = run_cli("-w", ws, "eval", "--dataset", example_root, "--model", ws / "pose/example",
                "--detections", bad)
    assert r.code == 3 and "bad.json" in r.err and "[0]" in r.err
    # negative sizes: exit 3 naming the entry; boxes beyond the image are clipped
    first = dict(coco[0])
    for k, box in enumerate(([10, 10, -5, 20], [700, 10, 50, 50])):
        f, r = eval_dets(f"edge{k}", [{**first, "bbox": box}])
        assert r.code == 3 and str(f) in r.err and "Traceback" not in r.err, r.err
        assert ("[0].bbox" in r.err) == (k == 0)          # the second: nothing left to estimate
    wide = [{**d, "bbox": [d["bbox"][0] - 1000, d["bbox"][1], d["bbox"][2] + 1000,
                           d["bbox"][3]]} for d in coco]      # from x = -1000 to x + w
    by_hand = [{**d, "bbox": [0, d["bbox"][1], d["bbox"][0] + d["bbox"][2], d["bbox"][3]]}
               for d in coco]                                  # the same cut at x = 0
    (_, r0), (_, r1) = eval_dets("clip0", wide), eval_dets("clip1", by_hand)
    assert r0.code == r1.code == 0, r0.err + r1.err
    assert _poses(r0.json()["results"]) == _poses(r1.json()["results"])
    # detections of an object the model lacks only: exit 3 naming the file, and no CSV left
    res_dir = ws / "results"
    before = set(res_dir.iterdir())
    f, r = eval_dets("other", [{**first, "category_id": 99}])
    assert r.code == 3 and str(f) in r.err and "99" in r.err
    assert set(res_dir.iterdir()) == before


def _train_real_images(root) -> set[tuple[int, int]]:
    """(scene, im_id) of an export's train_real images."""
    return {(int(sd.name), int(p.stem)) for sd in (root / "train_real").glob("[0-9]*")
            for p in (sd / "rgb").iterdir()}


def _poses(csv_path: str) -> list[tuple]:
    """(scene, im, obj, score, R, t) of a results CSV, the time column left out."""
    rows = open(csv_path).read().strip().splitlines()[1:]
    return [tuple(r.split(",")[:6]) for r in rows]


def test_train_pose_bad_inputs(run_cli, example_export, tmp_path):
    ws = tmp_path / "ws"
    (tmp_path / "empty").mkdir()
    res = run_cli("-w", ws, "train-pose", "--dataset", tmp_path / "empty", "--preset", "tiny")
    assert res.code == 3 and "models_info.json" in res.err
    ds = tmp_path / "ds"
    shutil.copytree(example_export / "bop/example", ds, ignore=shutil.ignore_patterns(
        "xyz_crop"))
    res = run_cli("-w", ws, "train-pose", "--dataset", ds, "--preset", "tiny")
    assert res.code == 3 and "xyz_crop" in res.err
    res = run_cli("-w", ws, "train-pose", "--dataset", ds, "--preset", "tiny", "--obj", "7")
    assert res.code == 3 and "object 7 is not in the dataset" in res.err
    mesh = tmp_path / "mesh"            # a CAD mesh in place of a reconstruction is refused
    shutil.copytree(example_export / "bop/example", mesh)
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
            "property float y\nproperty float z\nelement face 1\n"
            "property list uchar int vertex_indices\nend_header\n").encode()
    faces = np.array([3], np.uint8).tobytes() + np.arange(3, dtype="<i4").tobytes()
    (mesh / "models/obj_000001.ply").write_bytes(head + np.eye(3, dtype="<f4").tobytes() + faces)
    res = run_cli("-w", ws, "train-pose", "--dataset", mesh, "--preset", "tiny")
    assert res.code == 3 and "obj_000001.ply" in res.err and "a mesh" in res.err, res.err
    res = run_cli("-w", ws, "eval", "--dataset", ds, "--model", tmp_path / "nope",
                  "--oracle-boxes")
    assert res.code == 3 and "model.pt" in res.err


def test_cpu_native_bf16_reads_the_cpuinfo_flags(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16 sha_ni\n")
    assert devices.cpu_native_bf16(str(info))
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 fma avx512f\n")
    assert not devices.cpu_native_bf16(str(info))
    assert not devices.cpu_native_bf16(str(tmp_path / "absent"))


def test_cpu_bf16_trains_in_bf16_and_is_refused_without_native_bf16(run_cli, example_export,
                                                                    tmp_path, monkeypatch):
    root = example_export / "bop/example"
    monkeypatch.setattr(devices, "cpu_native_bf16", lambda *a: False)
    with pytest.raises(UsageError, match="cpu_bf16"):
        PoseTraining(root, tmp_path / "x", _cfg(iterations=2, cpu_bf16=True), [1, 2])
    monkeypatch.setenv("SGPOSE_TRAIN_POSE_CPU_BF16", "true")
    res = run_cli("-w", tmp_path / "ws", "train-pose", "--dataset", root, "--preset", "tiny")
    assert res.code == 2 and "cpu_bf16" in res.err and "Traceback" not in res.err
    monkeypatch.delenv("SGPOSE_TRAIN_POSE_CPU_BF16")
    # bf16 where it is allowed (emulated on a CPU without it: slow, the same numbers)
    monkeypatch.setattr(devices, "cpu_native_bf16", lambda *a: True)
    runs = {}
    for bf in (False, True):
        tr = PoseTraining(root, tmp_path / f"bf{bf}", _cfg(iterations=3, cpu_bf16=bf), [1, 2])
        tr.train()
        runs[bf] = [r["loss"] for r in tr.log]
        with devices.autocast(tr.dev, bf):
            y = tr.net.backbone.stem[0](torch.rand(1, 3, 16, 16))
        assert y.dtype == (torch.bfloat16 if bf else torch.float32)
    assert np.isfinite(runs[True]).all()
    # the same initialisation and batches: near the float32 losses, yet not equal to them
    assert runs[True] != runs[False]
    np.testing.assert_allclose(runs[True][0], runs[False][0], rtol=0.05)


def test_cached_windows_give_the_same_batches_within_their_budget(example_export, tmp_path):
    """The loader's decoded-window cache (loader_cache_mb) changes no sample, augmented or
    plain, and holds no more than its budget."""
    root = example_export / "bop/example"
    cfg = replace(pose_preset("tiny"), iterations=5)
    plain = PoseTraining(root, tmp_path / "a", replace(cfg, loader_cache_mb=0.0), [1, 2])
    cached = PoseTraining(root, tmp_path / "b", replace(cfg, loader_cache_mb=64.0), [1, 2])
    small = PoseTraining(root, tmp_path / "c", replace(cfg, loader_cache_mb=1.0), [1, 2])
    for it in list(range(1, 40)) + list(range(1, 10)):      # the second pass reads the cache
        a, b, c = (t.load_batch(it) for t in (plain, cached, small))
        for f in dataclasses.fields(a):
            assert torch.equal(getattr(a, f.name), getattr(b, f.name)), f.name
            assert torch.equal(getattr(a, f.name), getattr(c, f.name)), f.name
    assert not plain.ds_syn.cache and len(cached.ds_syn.cache) > 10
    assert 0 < small.ds_syn.cache_bytes <= 2 ** 20 < cached.ds_syn.cache_bytes


def test_channels_last_and_the_stem_order_keep_the_networks_numbers():
    """The training network runs channels-last with its stem's ReLU after the pooling: the
    outputs and gradients of the plain layout and of the ReLU-before-pooling stem agree to
    float rounding (the stem's exactly)."""
    import copy

    import torch.nn as nn

    from sgpose_cli.pose.net import GDRNet, NetShape
    torch.manual_seed(0)
    net = GDRNet(NetShape(widths=(16, 32, 64, 128), head_ch=16, pnp_ch=16, fc=(32, 16),
                          regions=8, in_res=64))
    x, c2, cls = torch.rand(2, 3, 64, 64), torch.rand(2, 2, 16, 16), torch.zeros(2, dtype=int)
    cl = copy.deepcopy(net).to(memory_format=torch.channels_last)

    def run(n, xx):
        out = n(xx, c2, cls)
        sum(v.pow(2).mean() for v in out.values()).backward()
        return out, [p.grad for p in n.parameters()]
    (o1, g1), (o2, g2) = run(net, x), run(cl, x.contiguous(memory_format=torch.channels_last))
    for k in o1:
        assert torch.allclose(o1[k], o2[k], rtol=1e-4, atol=1e-5), k
    for a, b in zip(g1, g2):
        assert torch.allclose(a, b, rtol=1e-3, atol=1e-5)
    stem = net.backbone.stem
    old = nn.Sequential(stem[0], stem[1], nn.ReLU(), nn.MaxPool2d(3, 2, 1))
    xs = torch.randn(2, 3, 32, 32, requires_grad=True)
    ya, yb = stem(xs), old(xs)
    assert torch.equal(ya, yb)
    ga, = torch.autograd.grad(ya.sum(), xs)
    gb, = torch.autograd.grad(yb.sum(), xs)
    assert torch.equal(ga, gb)


def test_the_heads_one_class_output_is_the_every_class_conv_gathered():
    """GeometryHead computes only the ROI's class of its 1x1 output: the values and gradients
    of the every-class conv followed by the gather, to float rounding; and with classes that
    repeat in the batch the gradients are the same bit for bit from run to run (the backward
    of an indexed gather adds repeated rows in a racing order on 2 threads)."""
    from sgpose_cli.pose.net import GeometryHead
    torch.manual_seed(0)
    head = GeometryHead(32, 64, regions=32, n_classes=3)
    cls = torch.tensor([2, 0, 2, 2, 1, 2, 2, 0] * 2)
    x = torch.randn(len(cls), 32, 2, 2)
    g = torch.randn(len(cls), head.per_class, 16, 16)

    def grads(fn):
        head.zero_grad(set_to_none=True)
        y = fn()
        (y * g).sum().backward()
        return y.detach(), [p.grad.clone() for p in head.parameters()]

    def every_class():
        y = head.out(head.up(x))
        return y.view(len(cls), -1, head.per_class, 16, 16)[torch.arange(len(cls)), cls]

    def one_class():
        o = head(x, cls)
        return torch.cat([o["out_vis"][:, None], o["out_full"][:, None], o["out_xyz"],
                          o["out_region"]], 1)
    ya, ga = grads(every_class)
    yb, gb = grads(one_class)
    assert torch.allclose(ya, yb, rtol=1e-5, atol=1e-6)
    for a, b in zip(ga, gb):                  # float rounding of sums of up to 1024 terms
        assert (a - b).abs().max() <= 1e-5 * a.abs().max()
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        for _ in range(20):
            assert all(torch.equal(a, b) for a, b in zip(gb, grads(one_class)[1]))
    finally:
        torch.set_num_threads(n)


def _colour_augment_reference(img, rng, noise_levels=None, jpeg_prob=0.0):
    """colour_augment as written plainly (per-pixel broadcasting over the 3 channels)."""
    import cv2

    from sgpose_cli.pose.data import jpeg_roundtrip
    f32 = np.float32
    x = img.astype(f32) * f32(rng.uniform(0.6, 1.4)) * rng.uniform(0.8, 1.2, 3).astype(f32)
    m = x.mean(dtype=f32)
    x = (x - m) * f32(rng.uniform(0.6, 1.4)) + m
    g = x.mean(-1, keepdims=True, dtype=f32)
    x = (x - g) * f32(rng.uniform(0.5, 1.5)) + g
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.2))
    sd = rng.uniform(0, 0.04) if noise_levels is None else \
        noise_levels[rng.integers(len(noise_levels))]
    x += rng.normal(0, sd, x.shape).astype(f32)
    x = np.clip(x, 0, 1, out=x)
    if jpeg_prob > 0 and rng.random() < jpeg_prob:
        x = jpeg_roundtrip(x, int(rng.integers(60, 96)))
    return x


def test_colour_augment_is_its_plain_reference_bit_for_bit():
    """The row-wise colour augmentation gives the plain one's values exactly (the same draws,
    the same float32 operations), for odd sizes, noise levels and JPEG alike."""
    from sgpose_cli.pose.data import colour_augment
    for s in range(60):
        img = np.random.default_rng(100 + s).random((30 + s % 7, 41 - s % 5, 3)).astype(
            np.float32)
        levels = None if s % 2 else np.array([0.01, 0.02, 0.005])
        a = _colour_augment_reference(img, np.random.default_rng(s), levels, 0.3)
        b = colour_augment(img, np.random.default_rng(s), levels, 0.3)
        assert a.dtype == b.dtype == np.float32 and a.shape == b.shape == img.shape
        assert np.array_equal(a, b), s


def test_visible_box_rois_are_drawn_around_the_visible_box_and_decode_to_the_pose(
        example_export, tmp_path):
    """visib_box 1 draws every training ROI around the visible box (the test-time oracle's),
    its SITE target decodes back to the GT translation, and its window is the cached one;
    at 0 the ROIs stay amodal."""
    from sgpose_cli.geometry.camera import clip_xywh
    from sgpose_cli.geometry.roi import roi_window
    from sgpose_cli.pose import geometry as pg
    root = example_export / "bop/example"
    cfg = replace(pose_preset("tiny"), iterations=5, loader_cache_mb=64.0)
    runs = {v: PoseTraining(root, tmp_path / str(v), replace(cfg, visib_box=v), [1, 2])
            for v in (0.0, 1.0)}
    occluded = 0
    for v, run in runs.items():
        ds = run.ds_syn
        for i in range(len(ds)):
            it, s = ds.items[i], ds.sample(i, np.random.default_rng(i))
            w, h = ds.window(i).width, ds.window(i).height
            box = clip_xywh(it.bbox_visib if v else it.bbox_obj, w, h)
            np.testing.assert_allclose(s.box_wh, box[2:])
            occluded += v and not np.allclose(it.bbox_visib, it.bbox_obj)
            t = pg.site_decode(*(torch.as_tensor(np.asarray(a, float))[None] for a in
                                 (s.gt_site, s.K, s.center, s.box_wh, s.ratio)))
            np.testing.assert_allclose(t[0].numpy(), it.t, atol=1e-9)
            # the kept window holds the drawn ROI: no sample reads its files again
            assert ds.cache[i].holds(*roi_window(s.center, float(s.scale), w, h))
    assert occluded > 0


def test_tta_averages_the_jittered_rois_as_one_by_one_passes(monkeypatch):
    """forward_roi with tta: the maps are the plain ROI's; R, t are the chordal and arithmetic
    means of the grid's ROIs within TTA_INLIER_DEG of the plain one, each ROI here run through
    the network alone (the batch of 27 against 27 single passes)."""
    from sgpose_cli.geometry.rotations import geodesic_deg, rotation_mean
    from sgpose_cli.pose import geometry as pg
    from sgpose_cli.pose import infer
    from sgpose_cli.pose.net import GDRNet
    from sgpose_cli.pose.train import net_shape

    torch.manual_seed(0)
    cfg = pose_preset("tiny")
    model = infer.PoseModel(GDRNet(net_shape(cfg, 2)).eval(), cfg, [1, 2],
                            {2: np.array([-0.05, -0.04, -0.03])},
                            {2: np.array([0.10, 0.08, 0.06])})
    img = np.random.default_rng(0).random((120, 160, 3), dtype=np.float32)
    K = np.array([[200.0, 0, 80], [0, 200, 60], [0, 0, 1]])
    box = np.array([50.0, 30.0, 40.0, 52.0])
    plain = infer.forward_roi(model, img, K, 2, box)
    tta = infer.forward_roi(model, img, K, 2, box, tta=True)
    for k in ("vis", "full", "xyz", "uv"):
        np.testing.assert_allclose(tta[k], plain[k], atol=1e-5, err_msg=k)
    assert plain["n_tta"] == 1 and np.array_equal(tta["center"], plain["center"])
    grid = pg.roi_grid(box, (160, 120))
    Rs, ts = [], []
    for roi in grid:
        monkeypatch.setattr(pg, "roi_grid", lambda *a, r=roi, **k: [r])
        one = infer.forward_roi(model, img, K, 2, box, tta=True)
        Rs.append(one["R"])
        ts.append(one["t"])
    monkeypatch.undo()
    np.testing.assert_allclose(Rs[0], plain["R"], atol=1e-5)
    Rs, ts = np.stack(Rs), np.stack(ts)
    keep = geodesic_deg(Rs, Rs[:1]) <= infer.TTA_INLIER_DEG
    assert tta["n_tta"] == int(keep.sum()) >= 1
    np.testing.assert_allclose(tta["R"], rotation_mean(Rs[keep]), atol=1e-5)
    np.testing.assert_allclose(tta["t"], ts.mean(0), rtol=1e-5)
    assert not np.allclose(tta["t"], plain["t"], rtol=1e-4)    # the grid's ROIs differ


def test_tta_leaves_a_flipped_reading_out_of_the_rotation_mean():
    """tta_mean: a reading turned 180 deg from the plain ROI's (a symmetric object's other
    mode) stays out of the rotation mean, readings a few degrees off enter it."""
    from sgpose_cli.geometry.rotations import axis_angle_matrix, geodesic_deg, rotation_mean
    from sgpose_cli.pose.infer import TTA_INLIER_DEG, tta_mean

    R0 = axis_angle_matrix(0.7, np.array([1.0, 2.0, 0.5]))
    near = [R0 @ axis_angle_matrix(np.radians(d), np.array(a, float))
            for d, a in ((4, (1, 0, 0)), (-4, (1, 0, 0)), (6, (0, 1, 1)))]
    flip = R0 @ axis_angle_matrix(np.pi, np.array([0.0, 0.0, 1.0]))
    edge = R0 @ axis_angle_matrix(np.radians(TTA_INLIER_DEG + 1), np.array([0.0, 1.0, 0.0]))
    Rs = np.stack([R0, *near, flip, edge])
    ts = np.arange(18, dtype=float).reshape(6, 3)
    R, t, n = tta_mean(Rs, ts)
    assert n == 4
    np.testing.assert_allclose(R, rotation_mean(Rs[:4]), atol=1e-12)
    assert geodesic_deg(R, R0) < 3.0
    np.testing.assert_allclose(t, ts.mean(0))
