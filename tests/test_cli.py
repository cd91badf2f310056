"""CLI contract: help lists working commands, --json is one document, dry run, exit codes."""

from __future__ import annotations

import subprocess
import sys


def test_help_lists_working_commands(run_cli):
    res = run_cli("--help")
    assert res.code == 0
    listed = {ln.split()[0] for ln in res.out.split("Commands:")[1].splitlines() if ln.strip()}
    assert listed == {"make-example", "validate", "masks", "select-views", "reconstruct",
                      "render-occluded", "export-bop", "train-pose", "render-view", "eval",
                      "refine", "status"}


def test_json_dry_run_status_and_config_dump(run_cli, example_root, tmp_path):
    args = ["-w", tmp_path, "select-views", "--dataset", example_root, "--obj", "block", "--n",
            "3", "--min-visib", "0.5"]
    dry = run_cli(*args, "--dry-run", "--json")
    assert dry.code == 0 and dry.json()["status"] == "dry-run"
    assert dry.json()["units"][0]["status"] == "todo"
    assert not (tmp_path / "views").exists()
    run = run_cli(*args, "--json")
    assert run.code == 0 and len(run.out.strip().splitlines()) == 1   # exactly one document
    st = run_cli("-w", tmp_path, "status", "--json").json()
    assert [u["unit"] for u in st["units"]] == ["obj_000002"]
    cfgs = list((tmp_path / ".sgpose/runs").glob("*_select-views/config.toml"))
    assert len(cfgs) == 1 and "n = 3" in cfgs[0].read_text()
    stale = run_cli(*args[:-2], "--min-visib", "0.6", "--dry-run", "--json").json()
    assert stale["units"][0]["status"] == "todo" and stale["units"][0]["reason"] == \
        "parameters changed"


def test_interrupt_exits_130_and_leaves_no_marker(run_cli, example_root, tmp_path, monkeypatch):
    from sgpose_cli.views import views_file

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(views_file, "contact_sheet", boom)
    res = run_cli("-w", tmp_path, "select-views", "--dataset", example_root, "--obj", "mug",
                  "--n", "3", "--min-visib", "0.5")
    assert res.code == 130 and "interrupted" in res.err
    assert not list((tmp_path / ".sgpose" / "steps").rglob("*.done.json"))


def test_console_script_exit_codes(tmp_path):
    """The installed entry point maps errors to exit codes (usage 2, bad data 3)."""
    exe = [sys.executable, "-m", "sgpose_cli.cli.main"]
    r = subprocess.run(exe + ["validate", "--bogus-flag"], capture_output=True, text=True)
    assert r.returncode == 2
    r = subprocess.run(exe + ["validate", "--dataset", str(tmp_path / "nope")],
                       capture_output=True, text=True)
    assert r.returncode == 3 and "dataset folder is missing" in r.stderr
    (tmp_path / "ds").mkdir()
    r = subprocess.run(exe + ["validate", "--dataset", str(tmp_path / "ds")], capture_output=True,
                       text=True)
    assert r.returncode == 3 and "split folder is missing" in r.stderr
    assert "Traceback" not in r.stderr
