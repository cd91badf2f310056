"""Reliability against a hostile user: every case of the reliability issue, reproduced.

Broken output is never marked done; names resolve only from the dataset; outputs take the
umask; interrupted runs leave no orphans (or the next run sweeps them); bad values exit 2/3
naming where they came from; suspicious inputs warn; one process per unit; resumes are visible.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sgpose_cli.errors import InvalidInputError
from sgpose_cli.steps.engine import OutputCheckError, StepEngine, Unit, UnitBusyError


@pytest.fixture()
def views_ws(example_root, tmp_path, run_cli):
    """A workspace with the example mug's views file (8 views)."""
    ws = tmp_path / "ws"
    assert run_cli("-q", "-w", ws, "select-views", "--dataset", example_root, "--obj", "mug",
                   "--n", "8", "--min-visib", "0.6").code == 0
    return ws


# 1. broken output marked done -------------------------------------------------------------
@pytest.mark.parametrize("var,value", [("LR_MEANS", "nan"), ("N_INIT", "0"),
                                       ("INTERIOR_TOL", "inf"), ("LR_SCALES", "-1")])
def test_unusable_float_or_count_is_refused_naming_the_variable(run_cli, views_ws, monkeypatch,
                                                                var, value):
    monkeypatch.setenv(f"SGPOSE_RECONSTRUCT_{var}", value)
    res = run_cli("-w", views_ws, "reconstruct", "--obj", "1", "--iterations", "20",
                  "--resolution", "32")
    assert res.code == 3 and f"SGPOSE_RECONSTRUCT_{var}={value!r}" in res.err, res.err
    assert "<input>" not in res.err and "Traceback" not in res.err
    assert not list((views_ws / ".sgpose/steps").rglob("reconstruct/*.done.json"))


def test_output_that_fails_its_check_gets_no_marker(tmp_path):
    """A unit whose outputs fail its own check exits 1 naming the problem; no marker."""
    out = tmp_path / "o.txt"
    unit = Unit("u", {}, [], [out], run=lambda: out.write_text("x") and {},
                verify=lambda: ["o.txt holds NaN"])
    eng = StepEngine(tmp_path, "s")
    with pytest.raises(OutputCheckError, match="o.txt holds NaN") as e:
        eng.run([unit])
    assert e.value.exit_code == 1 and not eng.marker_path("u").exists()
    assert eng.check(unit)[0] == "todo"


def test_splat_with_nan_centres_or_too_few_surfels_is_unusable(tmp_path):
    from sgpose_cli.pipeline.reconstruct import splat_problems
    from sgpose_cli.splat.ply import SplatModel, write_splat_ply

    def model(n, nan=False):
        means = np.zeros((n, 3)) + np.arange(n)[:, None] * 0.01
        if nan:
            means[:] = np.nan
        return SplatModel(means, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 2), 0.01),
                          np.full(n, 0.5), np.zeros((n, 4, 3)), units="mm")
    write_splat_ply(tmp_path / "ok.ply", model(64))
    write_splat_ply(tmp_path / "nan.ply", model(64, nan=True))
    write_splat_ply(tmp_path / "few.ply", model(3))
    assert splat_problems(tmp_path / "ok.ply") == []
    assert "64 of 64 surfels have non-finite means" in splat_problems(tmp_path / "nan.ply")[0]
    assert "3 surfels" in splat_problems(tmp_path / "few.ply")[0]


# 2. a silent wrong object ----------------------------------------------------------------
def test_lm_names_do_not_resolve_on_a_dataset_with_its_own(run_cli, example_root, tmp_path):
    res = run_cli("-w", tmp_path, "select-views", "--dataset", example_root, "--obj", "ape")
    assert res.code == 2 and "unknown object 'ape'" in res.err
    assert "block, mug" in res.err and not (tmp_path / "views").exists()


def test_reconstruct_without_views_says_which_command_writes_them(run_cli, tmp_path):
    res = run_cli("-w", tmp_path, "reconstruct", "--obj", "mug")
    assert res.code == 2 and "select-views" in res.err and "unknown object" not in res.err
    res = run_cli("-w", tmp_path, "reconstruct", "--obj", "1")
    assert res.code == 3 and "views.json" in res.err and "select-views" in res.err


def test_known_bop_dataset_without_dataset_info_keeps_its_names(tmp_path):
    from sgpose_cli.bop.dataset import dataset_obj_names
    from sgpose_cli.bop.io import BopDataset
    for name, want in (("lmo", 8), ("other", None)):
        (tmp_path / name).mkdir()
        assert dataset_obj_names(BopDataset(tmp_path / name)).get("driller") == want


# 3. files only the owner can read ---------------------------------------------------------
def test_outputs_take_the_umask(tmp_path):
    from sgpose_cli.steps.atomic import atomic_dir, atomic_write_text
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "f.json", "{}")
        with atomic_dir(tmp_path / "d") as d:
            (d / "x").write_text("1")
        os.umask(0o027)
        atomic_write_text(tmp_path / "g.json", "{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "f.json").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755
    assert stat.S_IMODE((tmp_path / "g.json").stat().st_mode) == 0o640


# 4. orphans -------------------------------------------------------------------------------
def test_stale_temporaries_are_listed_then_swept_by_their_unit(run_cli, tmp_path):
    stale = tmp_path / ".example.ab12cd.sgpose-tmp"
    (stale / "test").mkdir(parents=True)
    (stale / "test" / "junk.png").write_bytes(b"x" * 100)
    st = run_cli("-w", tmp_path, "status", "--json").json()
    assert st["stale_temporaries"] == [str(stale)]
    res = run_cli("-w", tmp_path, "make-example", "--n", "2")
    assert res.code == 0 and not stale.exists()
    assert "removed 1 stale temporaries" in res.err
    assert run_cli("-w", tmp_path, "status", "--json").json()["stale_temporaries"] == []


def test_sigterm_exits_143_and_leaves_no_temporary(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "sgpose_cli.cli.main", "-w", str(tmp_path),
                             "make-example", "--n", "400"], stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob(".example.*.sgpose-tmp/test")):
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "terminated" in err, err
    assert not list(tmp_path.glob("*sgpose-tmp*")) and not (tmp_path / "example").exists()


def _children(pid: int) -> list[int]:
    """The pids whose parent is pid (from /proc)."""
    out = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(d.name))
    return out


def _running(pid: int) -> bool:
    """Whether pid exists and has not exited (a zombie has)."""
    try:
        return (Path(f"/proc/{pid}") / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _raised_in(filename: str, function: str, exc: BaseException) -> tuple:
    """sys.exc_info() of exc raised in `function` of a module compiled as `filename`."""
    src = (f"def {function}(exc):\n    try:\n        raise exc\n"
           "    except BaseException:\n        return sys.exc_info()\n")
    space = {"sys": sys}
    exec(compile(src, filename, "exec"), space)
    return space[function](exc)


def test_loader_processes_drop_only_the_resource_sharers_torn_connections():
    from sgpose_cli.pose.train import quiet_torn_transfers
    seen = []
    hook = quiet_torn_transfers(lambda *info: seen.append(info[0]))
    sharer = "/usr/lib/python3/multiprocessing/resource_sharer.py"
    for exc in (BrokenPipeError(32, "Broken pipe"), ConnectionResetError(104, "reset"), EOFError()):
        hook(*_raised_in(sharer, "_serve", exc))
    assert seen == []           # the main process broke the handshake off: nothing printed
    hook(*_raised_in(sharer, "_serve", ValueError("a bug")))
    hook(*_raised_in("/work/sgpose_cli/pose/data.py", "_serve", BrokenPipeError(32, "pipe")))
    hook(*_raised_in(sharer, "register", OSError(5, "I/O")))
    hook(ValueError, ValueError("no traceback"), None)
    assert seen == [ValueError, BrokenPipeError, OSError, ValueError]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")
def test_sigint_stops_train_pose_and_its_loader_processes(example_export, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(example_export, ws)
    log = tmp_path / "stderr.txt"
    env = {**os.environ, "SGPOSE_TRAIN_POSE_LOADER_WORKERS": "2", "SGPOSE_PROGRESS_EVERY": "0.2"}
    with log.open("w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "sgpose_cli.cli.main", "-w", str(ws),
                                 "train-pose", "--dataset", str(ws / "bop/example"), "--preset",
                                 "tiny", "--iterations", "100000"], stderr=err, env=env)
    deadline = time.time() + 120
    while time.time() < deadline and "/100000" not in log.read_text():   # training, not set-up
        time.sleep(0.1)
    workers = _children(proc.pid)
    assert "/100000" in log.read_text() and len(workers) == 2, (workers, log.read_text())
    proc.send_signal(signal.SIGINT)      # the main process only, as `kill -INT PID`
    proc.wait(timeout=60)
    err = log.read_text()
    assert proc.returncode == 130 and err.rstrip().endswith("sgpose: interrupted"), err
    assert "Traceback" not in err
    assert not [p for p in workers if _running(p)]
    assert not list(ws.rglob("*sgpose-tmp*"))


# 5. exceptions where exit 2/3 belongs -----------------------------------------------------
@pytest.mark.parametrize("content", ["", "scene_id,im_id,obj_id,score,R,t,time\n"])
def test_eval_of_an_empty_results_file_is_invalid_input(run_cli, example_root, tmp_path,
                                                        content):
    csv = tmp_path / "empty_example-test.csv"
    csv.write_text(content)
    res = run_cli("-w", tmp_path, "eval", "--dataset", example_root, "--results", csv)
    assert res.code == 3 and "no estimates" in res.err and "KeyError" not in res.err


@pytest.mark.parametrize("env,toml,needle", [
    ({"SGPOSE_SELECT_VIEWS_N": "-3"}, None, "SGPOSE_SELECT_VIEWS_N='-3'"),
    (None, "[select-views]\nn = -4\n", "select-views.n"),
    ({"SGPOSE_SELECT_VIEWS_STRATEGY": "best"}, None, "SGPOSE_SELECT_VIEWS_STRATEGY='best'"),
    ({"SGPOSE_SELECT_VIEWS_MIN_VISIB": "5"}, None, "SGPOSE_SELECT_VIEWS_MIN_VISIB='5'"),
])
def test_select_views_config_values_are_checked(run_cli, example_root, tmp_path, monkeypatch,
                                                env, toml, needle):
    for k, v in (env or {}).items():
        monkeypatch.setenv(k, v)
    if toml:
        (tmp_path / "sgpose.toml").write_text(toml)
    res = run_cli("-w", tmp_path, "select-views", "--dataset", example_root, "--obj", "mug")
    assert res.code == 3 and needle in res.err and "<input>" not in res.err, res.err


def test_more_bad_values_get_their_exit_codes(run_cli, views_ws, example_root, tmp_path,
                                              monkeypatch):
    monkeypatch.setenv("SGPOSE_RECONSTRUCT_PRUNE_AT", "abc")
    res = run_cli("-w", views_ws, "reconstruct", "--obj", "mug")
    assert res.code == 3 and "SGPOSE_RECONSTRUCT_PRUNE_AT='abc'" in res.err
    monkeypatch.delenv("SGPOSE_RECONSTRUCT_PRUNE_AT")
    monkeypatch.setenv("SGPOSE_RECONSTRUCT_PRUNE_AT", "0.2,0.4")   # a list parses
    res = run_cli("-w", views_ws, "reconstruct", "--obj", "mug", "--dry-run", "--json")
    assert res.code == 0
    res = run_cli("-w", views_ws, "reconstruct", "--obj", "mug", "--resolution", "2")
    assert res.code == 2 and "--resolution" in res.err
    res = run_cli("-w", tmp_path, "select-views", "--dataset", example_root, "--obj", "mug",
                  "--n", "500")
    assert res.code == 2 and "only" in res.err
    (tmp_path / "sgpose.toml").write_bytes(b"[select-views]\nn = 3 # \xff\xfe\n")
    res = run_cli("-w", tmp_path, "select-views", "--dataset", example_root, "--obj", "mug")
    assert res.code == 3 and "not UTF-8" in res.err


def test_a_marker_that_is_not_an_object_means_todo(run_cli, example_root, tmp_path):
    args = ["-w", tmp_path, "select-views", "--dataset", example_root, "--obj", "mug", "--n",
            "3", "--min-visib", "0.5"]
    assert run_cli(*args).code == 0
    marker = tmp_path / ".sgpose/steps/select-views/obj_000001.done.json"
    marker.write_text("[]")
    st = run_cli("-w", tmp_path, "status", "--json")
    assert st.code == 0 and st.json()["units"][0]["broken"] is True
    again = run_cli(*args, "--json")
    assert again.code == 0 and again.json()["units"][0]["status"] == "done"
    assert isinstance(json.loads(marker.read_text()), dict)


def _view_files(tmp_path, width=64, t=(0, 0, 300.0)):
    (tmp_path / "cam.json").write_text(json.dumps({"cam_K": [80, 0, 31.5, 0, 80, 31.5, 0, 0, 1],
                                                   "width": width, "height": 64}))
    (tmp_path / "pose.json").write_text(json.dumps({"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                                                    "cam_t_m2c": list(t)}))


def _tiny_splat(path):
    from sgpose_cli.splat.ply import SplatModel, write_splat_ply
    g = np.random.default_rng(0)
    n = 50
    write_splat_ply(path, SplatModel(g.normal(0, 30, (n, 3)), np.tile([1.0, 0, 0, 0], (n, 1)),
                                     np.full((n, 2), 5.0), np.full(n, 0.8), np.zeros((n, 4, 3)),
                                     units="mm"))


def test_render_view_refuses_a_negative_width_and_warns_on_metres(run_cli, tmp_path):
    _tiny_splat(tmp_path / "m.ply")
    _view_files(tmp_path, width=-5)
    args = ["render-view", "--model", tmp_path / "m.ply", "--camera", tmp_path / "cam.json",
            "--pose", tmp_path / "pose.json", "--out", tmp_path / "v.npz"]
    res = run_cli(*args)
    assert res.code == 3 and "'width'" in res.err and not (tmp_path / "v.npz").exists()
    _view_files(tmp_path, t=(0, 0, 0.3))   # metres
    res = run_cli(*args)
    assert res.code == 0 and "in metres?" in res.err
    _view_files(tmp_path)
    assert "in metres?" not in run_cli(*args).err


# 6. accepted silently ---------------------------------------------------------------------
def test_eval_warns_on_metres_duplicates_and_unknown_objects(run_cli, example_root, tmp_path):
    from sgpose_cli.bop.results import format_results
    from sgpose_cli.metrics.evaluate import gt_as_results
    ests = gt_as_results(example_root, "test")
    metres = [{**e, "t": e["t"] / 1000.0} for e in ests]
    (tmp_path / "m_example-test.csv").write_text(format_results(metres))
    res = run_cli("-w", tmp_path, "eval", "--dataset", example_root, "--results",
                  tmp_path / "m_example-test.csv")
    assert res.code == 0 and "look like metres" in res.err
    extra = ests + [ests[0], {**ests[1], "obj_id": 99}]
    (tmp_path / "d_example-test.csv").write_text(format_results(extra))
    res = run_cli("-w", tmp_path, "eval", "--dataset", example_root, "--results",
                  tmp_path / "d_example-test.csv")
    assert res.code == 0 and "1 duplicate rows" in res.err and "obj_id 99" in res.err
    assert "look like metres" not in res.err


def test_misspelt_toml_table_warns(run_cli, example_root, tmp_path):
    (tmp_path / "sgpose.toml").write_text("[select_views]\nn = 3\n")
    res = run_cli("-w", tmp_path, "select-views", "--dataset", example_root, "--obj", "mug",
                  "--n", "3", "--min-visib", "0.5")
    assert res.code == 0 and "[select_views] is read by no step" in res.err
    assert "did you mean [select-views]" in res.err


def test_validate_checks_the_mask_files(run_cli, example_copy):
    assert run_cli("validate", "--dataset", example_copy).code == 0
    gone = example_copy / "test/000001/mask_visib/000003_000001.png"
    gone.unlink()
    res = run_cli("validate", "--dataset", example_copy)
    assert res.code == 3 and str(gone) in res.err


# 7. one run per unit ----------------------------------------------------------------------
HOLD = """
import sys, time
from sgpose_cli.steps.engine import StepEngine
with StepEngine(sys.argv[1], "masks").lock("u"):
    print("locked", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def test_a_second_process_on_the_same_unit_stops_or_waits(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path), "1.5"],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    ran = []
    unit = Unit("u", {}, [], [], run=lambda: ran.append(1) or {})
    with pytest.raises(UnitBusyError, match=f"being written by pid {proc.pid}"):
        StepEngine(tmp_path, "masks").run([unit])
    assert ran == []
    t0 = time.time()
    res = StepEngine(tmp_path, "masks", wait=True).run([unit])
    assert res[0].status == "done" and ran == [1] and time.time() - t0 > 0.3
    proc.wait(timeout=10)


def test_two_cli_processes_on_one_unit_do_the_work_once(example_root, tmp_path):
    cmd = [sys.executable, "-m", "sgpose_cli.cli.main", "-w", str(tmp_path), "make-example",
           "--n", "30", "--json"]
    a = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    b = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    a.communicate(timeout=120)
    assert a.returncode == 0
    if b.returncode == 1:     # a still held the unit
        assert "is being written by pid" in b.stderr
        assert json.loads(b.stdout)["status"] == "error"
    else:                     # a had finished already: b found it done
        assert json.loads(b.stdout)["status"] == "skipped"
    w = subprocess.run(cmd + ["--wait", "--force"], capture_output=True, text=True, timeout=120)
    assert w.returncode == 0


# 8. what happened, visible ----------------------------------------------------------------
def test_resume_is_logged_and_shown_in_the_dry_run(run_cli, views_ws, monkeypatch):
    from sgpose_cli.recon.trainer import Trainer
    monkeypatch.setenv("SGPOSE_RECONSTRUCT_CHECKPOINT_EVERY", "20")
    args = ["-w", views_ws, "reconstruct", "--obj", "mug", "--iterations", "40",
            "--resolution", "32"]
    orig = Trainer.step

    def stop(self, it):
        if it == 30:
            raise KeyboardInterrupt
        return orig(self, it)
    monkeypatch.setattr(Trainer, "step", stop)
    assert run_cli(*args).code == 130
    monkeypatch.setattr(Trainer, "step", orig)
    dry = run_cli(*args, "--dry-run", "--json").json()
    assert "resuming obj_000001 at iteration 20/40" in dry["units"][0]["reason"]
    res = run_cli(*args)
    assert res.code == 0 and "resuming obj_000001 at iteration 20/40" in res.err
    m = json.loads((views_ws / "splats/obj_000001/metrics.json").read_text())
    assert m["resumed_at"] == 20


def test_json_errors_are_one_document(run_cli, example_root, tmp_path):
    res = run_cli("-w", tmp_path, "select-views", "--dataset", example_root, "--obj", "ape",
                  "--json")
    doc = res.json()
    assert res.code == 2 and doc["status"] == "error" and doc["exit"] == 2
    assert "unknown object" in doc["message"]
    res = run_cli("-w", tmp_path, "validate", "--dataset", tmp_path / "nope", "--json")
    assert res.code == 3 and res.json()["exit"] == 3


def test_invalid_input_error_names_a_label_without_input_placeholder():
    assert str(InvalidInputError("SGPOSE_X='1'", "bad")) == "SGPOSE_X='1': bad"
