"""The export as GDRNPP and bop_toolkit read it (binary check, pickles under both numpy module
layouts, the default xyz_root, fps points, COCO boxes, one depth scale, the generated GDRNPP
files), files from elsewhere that would run code, and the hostile-input cases of the issue."""

from __future__ import annotations

import json
import os
import pickle
import pickletools
import runpy
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from gdrnpp_readers import Numpy1Unpickler, Numpy2Unpickler, is_binary, load_ply_vertices
from sgpose_cli.bop import io


def _plys(root: Path) -> list[Path]:
    return sorted(root.glob("models*/*.ply"))


def test_every_model_ply_opens_in_gdrnpp_reader(example_export, example_root):
    root = example_export / "bop/example"
    for p in _plys(root) + _plys(example_root):
        text = p.read_bytes()
        header_binary = b"format binary" in text[:text.find(b"end_header")]
        assert is_binary(p) == header_binary, p          # opened in the mode it was written in
        v = load_ply_vertices(p)
        assert len(v["x"]) > 100 and np.isfinite(v["x"]).all(), p
    for p in _plys(root):                                 # the reconstructions' point clouds
        v = load_ply_vertices(p)
        ours = io.load_ply(p).pts
        assert np.allclose(np.stack([v["x"], v["y"], v["z"]], 1), ours, atol=1e-3)
        assert (v["alpha"] == 255).all()


def _globals(data: bytes) -> set[str]:
    names, strings = set(), []
    for op, arg, _ in pickletools.genops(data):
        if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE"):
            strings.append(arg)
        elif op.name == "STACK_GLOBAL":
            names.add(".".join(strings[-2:]))
        elif op.name == "GLOBAL":
            names.add(arg.replace(" ", "."))
    return names


def test_pickles_load_under_numpy_1_and_2_module_names(example_export):
    root = example_export / "bop/example"
    files = sorted((root / "train_pbr/xyz_crop").glob("*/*-xyz.pkl"))[:5] + \
        [root / "models/fps_points.pkl"]
    for p in files:
        data = p.read_bytes()
        assert _globals(data) <= {"numpy.ndarray", "builtins.bytearray"}, p
        a, b = Numpy1Unpickler(data).load(), Numpy2Unpickler(data).load()
        assert pickle.loads(data).keys() == a.keys() == b.keys()
    crop = Numpy1Unpickler(files[0].read_bytes()).load()
    assert crop["xyz_crop"].dtype == np.float16 and crop["xyz_crop"].flags.writeable
    # every kind of value a crop or fps file holds survives our own reader
    from sgpose_cli.bop import portable_pickle
    doc = {"a": np.arange(6, dtype=np.float16).reshape(2, 3), "n": np.int64(3),
           "f": np.float32(0.5), "l": [1, 2.5, "s"], "t": (np.zeros((0, 3)), None, True)}
    back = portable_pickle.loads(portable_pickle.dumps(doc))
    assert np.array_equal(back["a"], doc["a"]) and back["a"].dtype == np.float16
    assert back["n"] == 3 and type(back["n"]) is int and back["f"] == 0.5
    assert back["l"] == doc["l"] and back["t"][0].shape == (0, 3) and back["t"][1:] == (None, True)
    # a numpy-2 pickle of the old writer names numpy._core: numpy 1 cannot open it
    old = pickle.dumps({"xyz_crop": np.zeros((2, 2, 3), np.float16)}, protocol=4)
    with pytest.raises(ModuleNotFoundError):
        Numpy1Unpickler(old).load()


def test_gdrnpp_layout_fps_points_and_dataset_files(example_export, tmp_path):
    root = example_export / "bop/example"
    gt = io.load_scene_gt(root / "train_pbr/000000/scene_gt.json")
    for im, insts in gt.items():                          # GDRNPP's default xyz_root
        for k in range(len(insts)):
            assert (root / f"train_pbr/xyz_crop/000000/{im:06d}_{k:06d}-xyz.pkl").is_file()
    assert not (root / "xyz_crop").exists()
    fps = pickle.loads((root / "models/fps_points.pkl").read_bytes())
    pts = io.load_ply(root / "models/obj_000001.ply").pts / 1000.0
    f8 = fps["1"]["fps8_and_center"]
    assert f8.shape == (9, 3) and np.allclose(f8[-1], pts.mean(0))
    centre = (pts.max(0) + pts.min(0)) / 2
    assert np.isclose(np.linalg.norm(f8[0] - centre), np.linalg.norm(pts - centre, axis=1).max(),
                      atol=1e-6)                          # init_center: farthest from the box
    assert np.allclose(fps["1"]["fps256_and_center"][:8], f8[:8])
    # the generated reference module runs in a GDRNPP-shaped tree
    g = tmp_path / "gdrnpp"
    shutil.copytree(root / "gdrnpp" / "ref", g / "ref")
    (g / "datasets/BOP_DATASETS").mkdir(parents=True)
    os.symlink(root, g / "datasets/BOP_DATASETS/example")
    ref = runpy.run_path(str(g / "ref/sgpose_example.py"))
    assert ref["id2obj"] == {1: "mug", 2: "block"}
    assert set(ref["get_models_info"]()) == {"1", "2"}
    assert ref["get_fps_points"]()["2"]["fps32_and_center"].shape == (33, 3)
    info = io.load_models_info(root / "models/models_info.json")
    assert np.allclose(ref["diameters"], [info[1]["diameter"] / 1000, info[2]["diameter"] / 1000],
                       atol=1e-6)
    for p in (root / "gdrnpp").rglob("*.py"):
        compile(p.read_text(), str(p), "exec")
    text = (root / "gdrnpp/core/gdrn_modeling/datasets/sgpose_example_pbr.py").read_text()
    assert "def register_with_name_cfg" in text and "example_pbr_train" in text


def test_coco_boxes_depth_scale_and_real_split(example_export):
    root = example_export / "bop/example"
    sd = root / "train_pbr/000000"
    coco = json.loads((sd / "scene_gt_coco.json").read_text())
    want = []                    # pycoco_utils.bbox_from_binary_mask of the full mask: +1
    for im, insts in sorted(io.load_scene_gt(sd / "scene_gt.json").items()):
        for k in range(len(insts)):
            if io.read_mask(io.mask_file(sd, im, k, visib=True)).any():
                ys, xs = np.nonzero(io.read_mask(io.mask_file(sd, im, k)))
                want.append([int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1),
                             int(ys.max() - ys.min() + 1)])
    assert [a["bbox"] for a in coco["annotations"]] == want
    scale = io.load_json(root / "camera.json")["depth_scale"]
    for split in ("train_pbr", "train_real"):
        for sd in sorted((root / split).glob("[0-9]*")):
            cams = io.load_scene_camera(sd / "scene_camera.json")
            assert {c["depth_scale"] for c in cams.values()} == {scale}
    real = sorted((root / "train_real").glob("[0-9]*/rgb/*"))
    assert real and all(p.suffix == ".jpg" for p in real)


def test_model_and_checkpoints_open_with_plain_torch_load(example_export, tmp_path, run_cli):
    ws = tmp_path / "ws"
    shutil.copytree(example_export, ws, symlinks=True)
    res = run_cli("-q", "-w", ws, "train-pose", "--dataset", ws / "bop/example", "--preset",
                  "tiny", "--iterations", "3")
    assert res.code == 0, res.err
    st = torch.load(ws / "pose/example/model.pt")         # weights_only, the default
    assert st["format"] == "sgpose-pose-model" and st["version"] == 1
    torch.load(ws / "pose/example/ckpt/last.pt")
    # a truncated checkpoint: exit 3 naming it; --force starts over
    ckpt = ws / "pose/example/ckpt/last.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:3000])
    res = run_cli("-w", ws, "train-pose", "--dataset", ws / "bop/example", "--preset", "tiny",
                  "--iterations", "4")
    assert res.code == 3 and str(ckpt) in res.err and "Traceback" not in res.err
    res = run_cli("-q", "-w", ws, "train-pose", "--dataset", ws / "bop/example", "--preset",
                  "tiny", "--iterations", "4", "--force")
    assert res.code == 0, res.err
    # a model.pt of random bytes
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "model.pt").write_bytes(np.random.default_rng(0).bytes(4000))
    res = run_cli("-w", ws, "eval", "--dataset", ws / "bop/example", "--split", "train_real",
                  "--model", bad, "--oracle-boxes")
    assert res.code == 3 and str(bad / "model.pt") in res.err


class _Boom:
    def __reduce__(self):
        return (os.system, ("touch PWNED",))


def test_a_file_that_would_run_a_command_is_refused(tmp_path, monkeypatch):
    from sgpose_cli import torch_files
    from sgpose_cli.bop import xyz_crop
    from sgpose_cli.errors import InvalidInputError
    monkeypatch.chdir(tmp_path)
    evil = tmp_path / "000000_000000-xyz.pkl"
    evil.write_bytes(pickle.dumps({"xyz_crop": _Boom(), "xyxy": [0, 0, 1, 1]}))
    with pytest.raises(InvalidInputError, match=str(evil)):
        xyz_crop.load(evil)
    pt = tmp_path / "model.pt"
    torch.save({"net": _Boom()}, pt)
    with pytest.raises(InvalidInputError, match=str(pt)):
        torch_files.load(pt, "pose model file")
    assert not (tmp_path / "PWNED").exists()


def test_export_is_independent_and_status_sees_changed_outputs(run_cli, example_export,
                                                               tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(example_export, ws, symlinks=True)
    src, dst = ws / "train_pbr/000000/scene_gt.json", ws / "bop/example/train_pbr/000000/" \
                                                          "scene_gt.json"
    good = dst.read_bytes()
    os.truncate(src, 3000)
    assert dst.read_bytes() == good                       # no shared inode
    doc = run_cli("-w", ws, "status", "--json").json()
    state = {(u["step"], u["unit"]): u["state"] for u in doc["units"]}
    assert state[("render-occluded", "train_pbr-000000")] == "stale"
    assert state[("export-bop", "example")] == "done"
    res = run_cli("-w", ws, "export-bop", "--include-real", "--dry-run")
    assert res.code == 3 and str(src) in res.err           # its broken input is named
    os.truncate(dst, 100)                                 # an output changed behind its back
    state = {(u["step"], u["unit"]): u for u in run_cli("-w", ws, "status", "--json").json()
             ["units"]}
    assert state[("export-bop", "example")]["state"] == "stale"


def test_a_moved_workspace_stays_up_to_date(run_cli, example_export, tmp_path):
    ws = tmp_path / "a"
    shutil.copytree(example_export, ws, symlinks=True)
    moved = tmp_path / "b"
    os.rename(ws, moved)
    res = run_cli("-w", moved, "export-bop", "--include-real", "--json")
    assert res.code == 0 and res.json()["units"][0]["status"] == "skipped", res.out
    res = run_cli("-w", moved, "reconstruct", "--obj", "mug,block", "--iterations", "500",
                  "--resolution", "48", "--dry-run", "--json")
    assert [u["status"] for u in res.json()["units"]] == ["skipped", "skipped"], res.out


def test_names_that_would_leave_the_workspace_are_usage_errors(run_cli, recon_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(recon_ws, ws)
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug", "--n", "2", "--split",
                  "../escape")
    assert res.code == 2 and "--split" in res.err
    assert not (tmp_path / "escape").exists()
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug", "--n", "2", "--layout", "split")
    assert res.code == 2 and "--poses" in res.err


def test_eval_model_of_an_object_it_lacks_is_refused(run_cli, example_export, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(example_export, ws, symlinks=True)
    assert run_cli("-q", "-w", ws, "train-pose", "--dataset", ws / "bop/example", "--obj", "mug",
                   "--preset", "tiny", "--iterations", "2").code == 0
    res = run_cli("-w", ws, "eval", "--dataset", ws / "bop/example", "--split", "train_real",
                  "--model", ws / "pose/example", "--oracle-boxes", "--obj", "block")
    assert res.code == 2 and "[1]" in res.err


def test_symmetries_of_an_object_the_export_lacks_are_refused(run_cli, example_export,
                                                             tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(example_export, ws, symlinks=True)
    sym = tmp_path / "sym.json"
    sym.write_text(json.dumps({"7": {"symmetries_discrete": [[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0,
                                                               0, 0, 0, 1]]}}))
    res = run_cli("-w", ws, "export-bop", "--symmetries", sym)
    assert res.code == 3 and "7" in res.err and str(sym) in res.err
    # a whole dataset's file: the others are named in a warning, the export's are used
    doc = json.loads(sym.read_text())
    sym.write_text(json.dumps({**doc, "1": doc["7"]}))
    res = run_cli("-w", ws, "export-bop", "--symmetries", sym, "--name", "withsym")
    assert res.code == 0 and "ignoring objects [7]" in res.err, res.err
    info = io.load_models_info(ws / "bop/withsym/models/models_info.json")
    assert "symmetries_discrete" in info[1] and "symmetries_discrete" not in info[2]


def test_shrinking_n_keeps_the_complete_chunks(run_cli, recon_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(recon_ws, ws)
    args = ["-w", ws, "render-occluded", "--obj", "mug", "--chunk-size", "2", "--json"]
    assert run_cli(*args, "--n", "5").code == 0
    doc = run_cli(*args, "--n", "4").json()
    assert [u["status"] for u in doc["units"]] == ["skipped", "skipped"]


def test_a_crafted_model_file_is_refused_by_the_cli(run_cli, example_export, tmp_path,
                                                    monkeypatch):
    monkeypatch.chdir(tmp_path)
    bad = tmp_path / "evil"
    bad.mkdir()
    torch.save({"format": "sgpose-pose-model", "version": 1, "net": _Boom()}, bad / "model.pt")
    res = run_cli("-w", tmp_path / "ws", "eval", "--dataset", example_export / "bop/example",
                  "--split", "train_real", "--model", bad, "--oracle-boxes")
    assert res.code == 3 and str(bad / "model.pt") in res.err
    assert not (tmp_path / "PWNED").exists()


def test_a_splat_ply_with_a_garbage_body_gives_one_message(tmp_path, recon_ws, run_cli):
    import warnings
    ws = tmp_path / "ws"
    shutil.copytree(recon_ws, ws)
    ply = ws / "splats/obj_000001/point_cloud.ply"
    raw = ply.read_bytes()
    head = raw[:raw.find(b"end_header\n") + 11]
    ply.write_bytes(head + np.random.default_rng(1).bytes(len(raw) - len(head)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_cli("-w", ws, "render-occluded", "--obj", "mug", "--n", "1")
    assert res.code == 3 and str(ply) in res.err, res.err
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]


def test_train_threads_are_sized_to_the_free_cores(monkeypatch):
    import types

    from sgpose_cli.pipeline import train_pose
    logs = []
    ctx = types.SimpleNamespace(log=logs.append)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert train_pose._size_threads(ctx, 2, busy=1.2) == 1 and "1.2 of 2 cores" in logs[0]
    assert train_pose._size_threads(ctx, 2, busy=0.1) == 2 and len(logs) == 1
    assert 0.0 <= train_pose.busy_cores(0.05) <= 2.5
    # a run that started on fewer threads takes the cores back once they are free, never fewer
    logs.clear()
    assert train_pose._regrow_threads(ctx, 2, 1, busy=1.3) == 1 and not logs
    assert train_pose._regrow_threads(ctx, 2, 1, busy=0.2) == 2 and "(was 1)" in logs[0]
    assert torch.get_num_threads() == 2
    assert train_pose._regrow_threads(ctx, 4, 2, busy=1.9) == 2 and len(logs) == 1
    torch.set_num_threads(2)
