"""Shared fixtures: the example dataset (made once per session), ../shared data, CLI runner."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
LMO = SHARED / "data" / "lmo"


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    """The real LM-O subset in ../shared (tests that need it skip without it)."""
    if not (LMO / "test" / "000002" / "scene_gt.json").is_file():
        pytest.skip("../shared/data/lmo is absent: this test needs the real LM-O subset")
    return LMO


@pytest.fixture(scope="session")
def example_root(tmp_path_factory) -> Path:
    """A 16-image example dataset (read-only by convention: copy it before writing)."""
    from sgpose_cli.example.make_example import ExampleConfig, make_example

    root = tmp_path_factory.mktemp("example") / "example"
    make_example(root, ExampleConfig(n_images=16, seed=3))
    return root


@pytest.fixture
def example_copy(example_root, tmp_path) -> Path:
    """A private writable copy of the example dataset."""
    dst = tmp_path / "example"
    shutil.copytree(example_root, dst)
    return dst


@pytest.fixture(scope="session")
def recon_ws(example_root, tmp_path_factory):
    """A workspace with short reconstructions (500 iterations, 48 px) of the mug and block
    (read-only by convention: copy it before writing)."""
    from sgpose_cli.cli.main import main
    ws = tmp_path_factory.mktemp("gen") / "ws"
    assert main(["-q", "-w", str(ws), "select-views", "--dataset", str(example_root), "--obj",
                 "mug,block", "--n", "6", "--min-visib", "0.6"]) == 0
    assert main(["-q", "-w", str(ws), "reconstruct", "--obj", "mug,block", "--iterations",
                 "500", "--resolution", "48"]) == 0
    return ws


@pytest.fixture(scope="session")
def example_export(recon_ws, tmp_path_factory):
    """recon_ws's copy with 12 rendered tabletop images exported with train_real."""
    from sgpose_cli.cli.main import main
    ws = tmp_path_factory.mktemp("export") / "ws"
    shutil.copytree(recon_ws, ws)
    assert main(["-q", "-w", str(ws), "render-occluded", "--obj", "mug,block", "--n",
                 "12"]) == 0
    assert main(["-q", "-w", str(ws), "export-bop", "--include-real"]) == 0
    return ws


class CliResult:
    def __init__(self, code: int, out: str, err: str):
        self.code, self.out, self.err = code, out, err

    def json(self):
        return json.loads(self.out)


@pytest.fixture
def run_cli(capsys):
    """Run `sgpose ARGS` in-process; returns exit code, stdout and stderr."""
    from sgpose_cli.cli.main import main

    def run(*args: str) -> CliResult:
        capsys.readouterr()
        code = main([str(a) for a in args])
        cap = capsys.readouterr()
        return CliResult(code, cap.out, cap.err)

    return run
