"""Interop and CLI polish, as a new user meets them: one option vocabulary, help everywhere,
progress in logs, readable figures, path-independent markers, public trimesh API."""

from __future__ import annotations

import json

import numpy as np
import pytest

from test_splat_ply import _model, _strip_comment


def test_every_command_has_an_example_and_every_option_help(run_cli):
    from sgpose_cli.cli.main import cli
    for name, cmd in cli.commands.items():
        assert cmd.epilog and "Example: sgpose" in cmd.epilog, name
        for p in cmd.params:
            assert getattr(p, "help", None), f"{name} {p.name}"
    top = run_cli("--help").out.split("Commands:")[1]
    assert "..." not in top                          # no description cut mid-sentence


def test_counts_objects_and_workspace_speak_one_vocabulary(run_cli, example_root, tmp_path):
    ws = tmp_path / "ws"
    res = run_cli("select-views", "-w", ws, "--dataset", example_root, "--obj", "mug,block",
                  "-n", "3", "--min-visib", "0.5", "--json")
    assert res.code == 0, res.err                    # -w after the subcommand, -n is the count
    assert [u["unit"] for u in res.json()["units"]] == ["obj_000001", "obj_000002"]
    assert (ws / "views/obj_000002/views.json").is_file()
    assert run_cli("status", "-w", ws, "--json").json()["units"]
    assert run_cli("-w", ws, "make-example", "--n", "2", "--dry-run", "--json").code == 0


def test_eval_takes_obj_and_shows_vsd_and_ar(run_cli, example_root, tmp_path):
    from sgpose_cli.bop.results import format_results
    from sgpose_cli.metrics.evaluate import gt_as_results
    csv = tmp_path / "gt_example-test.csv"
    csv.write_text(format_results(gt_as_results(example_root, "test")))
    res = run_cli("-w", tmp_path, "eval", "--dataset", example_root, "--results", csv,
                  "--obj", "mug")
    assert res.code == 0, res.err
    head = res.out.splitlines()[0].split()
    assert head[-1] == "vsd" and "BOP19 AR: 1.0000" in res.out
    assert [ln.split()[0] for ln in res.out.splitlines()[2:3]] == ["mug"]
    old = run_cli("-w", tmp_path, "eval", "--dataset", example_root, "--results", csv,
                  "--objects", "block", "--out", tmp_path / "e2", "--json")
    assert old.code == 0 and list(old.json()["per_object"]) == ["2"]


def test_masks_scene_listed_twice_is_one_unit_and_markers_ignore_path_spelling(
        run_cli, example_copy, tmp_path, monkeypatch):
    ws = tmp_path / "ws"
    res = run_cli("-w", ws, "masks", "--dataset", example_copy, "--scene", "1", "--scene", "1",
                  "--json")
    assert res.code == 0 and len(res.json()["units"]) == 1
    monkeypatch.chdir(example_copy.parent)
    again = run_cli("-w", ws, "masks", "--dataset", example_copy.name, "--json")
    assert again.json()["units"][0]["status"] == "skipped", again.json()


def test_render_view_units_option_json_and_labelled_png(run_cli, tmp_path):
    from sgpose_cli.bop.io import read_image
    from sgpose_cli.splat.ply import write_splat_ply
    write_splat_ply(tmp_path / "m.ply", _model(n=300, units="mm"))
    _strip_comment(tmp_path / "m.ply")
    (tmp_path / "cam.json").write_text(json.dumps({"cam_K": [500, 0, 159.5, 0, 500, 119.5, 0, 0,
                                                             1], "width": 320, "height": 240}))
    (tmp_path / "pose.json").write_text(json.dumps({"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                                                    "cam_t_m2c": [0, 0, 1500]}))
    args = ["render-view", "--model", tmp_path / "m.ply", "--camera", tmp_path / "cam.json",
            "--pose", tmp_path / "pose.json", "--out", tmp_path / "v.npz", "--png",
            tmp_path / "v.png"]
    res = run_cli(*args, "--json")
    doc = res.json()
    assert res.code == 0 and doc["units"] == "mm" and doc["units_source"].startswith("inferred")
    assert "no units comment" in res.err and "depth_median" in doc["maps"]
    res = run_cli(*args, "--units", "mm", "--json")
    assert res.json()["units_source"] == "given" and "no units comment" not in res.err
    assert read_image(tmp_path / "v.png").shape[1] > 4 * 200


def test_progress_lines_where_there_is_no_terminal(run_cli, example_root, tmp_path,
                                                   monkeypatch):
    ws = tmp_path / "ws"
    assert run_cli("-w", ws, "select-views", "--dataset", example_root, "--obj", "mug", "--n",
                   "6", "--min-visib", "0.6").code == 0
    monkeypatch.setenv("SGPOSE_PROGRESS_EVERY", "0")
    res = run_cli("-w", ws, "reconstruct", "--obj", "mug", "--iterations", "12",
                  "--resolution", "32")
    assert res.code == 0, res.err
    lines = [ln for ln in res.err.splitlines() if ln.startswith("reconstruct obj_000001: ")]
    assert len(lines) == 12 and lines[-1].startswith("reconstruct obj_000001: 12/12 (100%)")
    assert "ETA" in lines[0] and "loss" in lines[0]
    quiet = run_cli("-q", "-w", ws, "reconstruct", "--obj", "mug", "--iterations", "12",
                    "--resolution", "32", "--force")
    assert "reconstruct obj_000001: " not in quiet.err


def test_the_eta_reads_the_recent_rate_not_a_slow_start():
    from sgpose_cli.cli.common import window_rate
    # 10 units in the first 100 s (a cold start), then 10 units per second
    pts = [(0.0, 0), (100.0, 10)] + [(100.0 + 5 * k, 10 + 50 * k) for k in range(1, 41)]
    seen = []
    for p in pts:
        seen.append(p)
        rate = window_rate(seen, window=120.0)
    assert rate == pytest.approx(10.0)          # the whole run's mean is 1960 / 300 s
    assert seen[0][0] >= 300.0 - 120.0 - 5.0 and len(seen) <= 26     # the list stays short
    early = [(0.0, 0), (100.0, 10)]
    assert window_rate(early, window=120.0) == pytest.approx(0.1)
    assert window_rate([(3.0, 5)]) == 0.0


def test_figures_have_titles_axis_labels_legends_and_unit_bars():
    from sgpose_cli.figures import Panel, crop_box, grid_figure
    from sgpose_cli.recon.report import train_curve_figure
    log = [{"it": i, "loss": 1.0 / i, "image": 0.5 / i, "surfels": 100 + i, "psnr": 10 + i}
           for i in range(1, 30)]
    events = [{"it": 10, "event": "floater_prune"}, {"it": 12, "event": "warp"},
              {"it": 10, "event": "interior_prune"}]
    fig = train_curve_figure(log, events)
    assert all(a.get_xlabel() == "iteration" and a.get_ylabel() for a in fig.axes)
    legend = [t.get_text() for t in fig.axes[2].get_legend().get_texts()]
    assert legend == ["floater pruning", "interior pruning", "synthetic views warped"]
    img = np.zeros((20, 20, 3), np.uint8)
    d = np.ones((20, 20))
    fig = grid_figure([[Panel(img), Panel(d, cmap="RdBu_r", vmin=-1, vmax=1)]] * 2,
                      ["given view", "error"], colorbars={1: "rendered - GT depth (mm)"})
    assert [a.get_title() for a in fig.axes[:2]] == ["given view", "error"]
    assert any(a.get_xlabel() == "rendered - GT depth (mm)" for a in fig.axes)
    m = np.zeros((100, 200), bool)
    m[40:50, 100:120] = True
    ys, xs = crop_box(m, margin=0.5, min_side=10)
    assert ys.start <= 40 and ys.stop >= 50 and xs.start <= 100 and xs.stop >= 120
    assert xs.stop - xs.start < 60                   # cropped to the object, not the image


def test_mesh_normals_come_from_the_file_only(tmp_path):
    from sgpose_cli.bop.io import Model, load_ply, save_ply
    pts = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float)
    save_ply(tmp_path / "with.ply", Model(pts, np.array([[0, 1, 2]])))   # writes normals
    (tmp_path / "without.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n10 0 0\n0 10 0\n3 0 1 2\n")
    w = load_ply(tmp_path / "with.ply")
    assert w.normals is not None and np.allclose(np.abs(w.normals[:, 2]), 1)
    assert load_ply(tmp_path / "without.ply").normals is None


@pytest.mark.parametrize("path", ["pyproject.toml"])
def test_no_declared_dependency_goes_unused(path):
    """Every runtime dependency in pyproject.toml is imported somewhere in the package."""
    import re
    import tomllib
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    deps = tomllib.loads((root / path).read_text())["project"]["dependencies"]
    import_name = {"opencv-python-headless": "cv2", "tomli": "tomli"}
    src = "\n".join(p.read_text() for p in (root / "sgpose_cli").rglob("*.py"))
    for d in deps:
        name = re.split(r"[<>=;\s]", d, 1)[0]
        mod = import_name.get(name, name.replace("-", "_"))
        assert re.search(rf"^\s*(import|from) {mod}\b", src, re.M), name


def test_reconstruct_writes_degree_3_files_unless_compact(run_cli, example_root, tmp_path):
    from test_splat_ply import _props
    ws = tmp_path / "ws"
    assert run_cli("-w", ws, "select-views", "--dataset", example_root, "--obj", "mug", "--n",
                   "6", "--min-visib", "0.6").code == 0
    args = ["-q", "-w", ws, "reconstruct", "--obj", "mug", "--iterations", "10",
            "--resolution", "32"]
    out = ws / "splats/obj_000001"
    for extra, n_rest in (([], 45), (["--compact-ply"], 9)):
        assert run_cli(*args, *extra).code == 0
        for f in ("point_cloud.ply", "point_cloud_2dgs.ply"):
            assert len([p for p in _props(out / f) if p.startswith("f_rest_")]) == n_rest
