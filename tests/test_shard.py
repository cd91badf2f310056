"""`--shard K/N` on the step engine: unit i runs in shard i mod N; N shards over one workspace,
in any order, write byte for byte what one unsharded run writes."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from sgpose_cli.errors import UsageError
from sgpose_cli.steps.engine import SHARD_SKIP, StepEngine, Unit, parse_shard


def test_parse_shard_takes_k_of_n_and_refuses_the_rest():
    assert parse_shard("0/1") == (0, 1) and parse_shard("3/4") == (3, 4)
    for bad in ("4/4", "-1/2", "1", "a/b", "1/0", "1/2/3"):
        with pytest.raises(UsageError):
            parse_shard(bad)


def test_each_unit_runs_in_exactly_one_shard(tmp_path):
    ran = []

    def unit(i: int) -> Unit:
        out = tmp_path / f"u{i}.txt"
        return Unit(f"u{i}", {"i": i}, [], [out],
                    run=lambda: (ran.append(i), out.write_text(str(i)))[-1] and {})
    units = [unit(i) for i in range(7)]
    for k in (2, 0, 1):                                  # any order
        res = StepEngine(tmp_path, "demo", shard=(k, 3)).run(units)
        assert [r.status for r in res] == ["done" if i % 3 == k else "skipped"
                                           for i in range(7)]
        assert all(r.reason == SHARD_SKIP for i, r in enumerate(res) if i % 3 != k)
    assert sorted(ran) == list(range(7))
    eng = StepEngine(tmp_path, "demo")
    assert eng.complete(units) and all(r.status == "skipped" for r in eng.run(units))


def _files(ws: Path) -> dict:
    return {p.relative_to(ws): p.read_bytes() for d in ("train_pbr", "xyz_crop")
            for p in (ws / d).rglob("*") if p.is_file()}


def test_two_shards_write_what_one_run_writes(run_cli, recon_ws, tmp_path):
    wss = []
    for name in ("one", "two"):
        ws = tmp_path / name
        shutil.copytree(recon_ws, ws, ignore=shutil.ignore_patterns("train_pbr", "xyz_crop",
                                                                    "bop"))
        wss.append(ws)
    args = ["render-occluded", "--obj", "mug,block", "--n", "6", "--chunk-size", "2"]
    assert run_cli("-w", wss[0], *args).code == 0
    res = run_cli("-w", wss[1], *args, "--shard", "1/2", "--json")
    assert res.code == 0, res.err
    assert [u["status"] for u in res.json()["units"]] == ["skipped", "done", "skipped"]
    assert not (wss[1] / "train_pbr/000000").exists()
    assert run_cli("-w", wss[1], *args, "--shard", "0/2").code == 0
    one, two = _files(wss[0]), _files(wss[1])
    assert one == two and len(one) > 20
    res = run_cli("-w", wss[1], *args, "--json")              # unsharded: nothing left to do
    assert {u["status"] for u in res.json()["units"]} == {"skipped"}
    assert run_cli("-w", wss[1], *args, "--shard", "2/2").code == 2
