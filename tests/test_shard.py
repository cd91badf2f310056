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


def _reference_and_empty(run_cli, recon_ws, tmp_path, name: str) -> tuple[list, list]:
    """Two copies of recon_ws without training data: the first rendered by one plain
    render-occluded run (6 images, 3 units), the second (tmp_path/name) left to the test."""
    wss = []
    for n in ("one", name):
        ws = tmp_path / n
        shutil.copytree(recon_ws, ws, ignore=shutil.ignore_patterns("train_pbr", "xyz_crop",
                                                                    "bop"))
        wss.append(ws)
    args = ["render-occluded", "--obj", "mug,block", "--n", "6", "--chunk-size", "2"]
    assert run_cli("-w", wss[0], *args).code == 0
    return wss, args


def test_two_shards_write_what_one_run_writes(run_cli, recon_ws, tmp_path):
    wss, args = _reference_and_empty(run_cli, recon_ws, tmp_path, "two")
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


def test_worker_argv_and_inner_shards():
    from sgpose_cli.steps.executor import inner_shards, worker_argv
    argv = ["-w", "ws", "render-occluded", "--workers", "2", "--executor=local", "--shard",
            "1/3", "--n", "6"]
    assert worker_argv(argv, (4, 6)) == ["-w", "ws", "render-occluded", "--n", "6",
                                         "--shard", "4/6"]
    # worker j of W over outer shard (k, n) takes the units i % n == k, (i // n) % W == j
    shards = inner_shards((1, 3), 2)
    assert shards == [(1, 6), (4, 6)]
    for i in range(30):
        owners = [s for s in shards if i % s[1] == s[0]]
        assert len(owners) == (1 if i % 3 == 1 else 0)


def test_workers_write_what_one_process_writes(run_cli, recon_ws, tmp_path):
    wss, args = _reference_and_empty(run_cli, recon_ws, tmp_path, "workers")
    res = run_cli("-w", wss[1], *args, "--workers", "2", "--json")
    assert res.code == 0, res.err
    doc = res.json()
    assert [u["status"] for u in doc["units"]] == ["done"] * 3
    assert all(u["reason"] == "by a worker" and u["images"] == 2 for u in doc["units"]), doc
    assert "[worker 1]" in res.err
    one, two = _files(wss[0]), _files(wss[1])
    assert one == two and len(one) > 20
    res = run_cli("-w", wss[1], *args, "--workers", "2", "--json")   # all done: no workers
    assert {u["status"] for u in res.json()["units"]} == {"skipped"}
    assert "[worker" not in res.err


def test_a_failing_worker_fails_the_step_with_its_exit_code(tmp_path):
    from sgpose_cli.errors import SgposeError
    from sgpose_cli.steps.executor import ShardExecutor
    lines = []
    ex = ShardExecutor(["-w", str(tmp_path), "select-views", "--dataset",
                        str(tmp_path / "missing"), "--obj", "ape"], workers=2, log=lines.append)
    with pytest.raises(SgposeError) as e:
        ex((0, 1), 2)
    assert e.value.exit_code == 3 and "--shard 0/2" in str(e.value)
    assert any(x.startswith("[worker 1] ") and "missing" in x for x in lines)


def test_ray_tasks_write_what_one_process_writes(run_cli, recon_ws, tmp_path):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'sgpose[ray]')")
    import ray
    wss, args = _reference_and_empty(run_cli, recon_ws, tmp_path, "ray")
    try:
        res = run_cli("-w", wss[1], *args, "--executor", "ray", "--json")
    finally:
        ray.shutdown()
    assert res.code == 0, res.err
    assert [u["reason"] for u in res.json()["units"]] == ["by a worker"] * 3
    assert _files(wss[0]) == _files(wss[1])
