"""Step engine (markers, staleness, force, dry run, interruption) and config precedence."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import pytest

from sgpose_cli.steps.atomic import atomic_dir, atomic_write_text
from sgpose_cli.steps.config import resolve
from sgpose_cli.steps.engine import StepEngine, Unit


def _unit(tmp_path, calls, params=None, fail=False):
    inp = tmp_path / "in.txt"
    if not inp.exists():
        inp.write_text("a")
    out = tmp_path / "out" / "result.txt"

    def run():
        calls.append(1)
        with atomic_dir(out.parent) as d:
            if fail:
                (d / "partial.txt").write_text("x")
                raise KeyboardInterrupt
            (d / "result.txt").write_text(inp.read_text().upper())
        return {"n": 1}

    return Unit("u1", params or {"k": 1}, [inp], [out], run), inp, out


def test_skip_when_up_to_date_and_rerun_when_stale(tmp_path):
    calls = []
    ws = tmp_path / "ws"
    unit, inp, out = _unit(tmp_path, calls)
    eng = StepEngine(ws, "demo")
    assert [r.status for r in eng.run([unit])] == ["done"]
    assert out.read_text() == "A"
    marker = json.loads((ws / ".sgpose/steps/demo/u1.done.json").read_text())
    assert marker["params"] == {"k": 1} and len(marker["params_hash"]) == 64
    assert str(inp) in marker["inputs"]
    assert [r.status for r in eng.run([unit])] == ["skipped"] and len(calls) == 1
    # Parameters changed -> stale
    unit2, _, _ = _unit(tmp_path, calls, params={"k": 2})
    assert StepEngine(ws, "demo", dry_run=True).run([unit2])[0].reason == "parameters changed"
    assert len(calls) == 1  # dry run ran nothing
    # Input changed -> rerun
    inp.write_text("bb")
    res = eng.run([unit])[0]
    assert res.status == "done" and res.reason == "inputs changed" and out.read_text() == "BB"
    # Output deleted -> rerun; force -> rerun
    out.unlink()
    assert eng.run([unit])[0].reason.startswith("output missing")
    assert StepEngine(ws, "demo", force=True).run([unit])[0].status == "done"
    assert len(calls) == 4


def test_checksum_fingerprints_ignore_mtime(tmp_path):
    import os
    calls = []
    unit, inp, _ = _unit(tmp_path, calls)
    eng = StepEngine(tmp_path / "ws", "demo", checksum=True)
    eng.run([unit])
    st = inp.stat()
    os.utime(inp, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert eng.run([unit])[0].status == "skipped"
    marker = json.loads((tmp_path / "ws/.sgpose/steps/demo/u1.done.json").read_text())
    assert marker["inputs"][str(inp)] == "sha256:" + marker["content_sha256"][str(inp)]
    assert marker["content_sha256"][str(inp)] == hashlib.sha256(b"a").hexdigest()
    inp.write_text("b")             # the same size, other bytes: a sha256 that differs
    assert eng.run([unit])[0].reason == "inputs changed"


def _touch(path, seconds=1):
    """Move a file's mtime forward, its bytes untouched (a copy without -a, a remount)."""
    import os
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + seconds * 10**9))


def test_a_file_whose_mtime_alone_moved_is_unchanged_by_its_sha256(tmp_path):
    calls = []
    unit, inp, out = _unit(tmp_path, calls)
    ws = tmp_path / "ws"
    eng = StepEngine(ws, "demo")
    eng.run([unit])
    marker = json.loads((ws / ".sgpose/steps/demo/u1.done.json").read_text())
    assert marker["content_sha256"] == {str(inp): hashlib.sha256(b"a").hexdigest(),
                                        str(out): hashlib.sha256(b"A").hexdigest()}
    _touch(inp)
    _touch(out)
    assert eng.run([unit])[0].status == "skipped" and len(calls) == 1
    inp.write_text("b")             # the same size, other bytes
    _touch(inp, 2)
    res = eng.run([unit])[0]
    assert res.reason == "inputs changed" and out.read_text() == "B" and len(calls) == 2
    out.write_text("X")
    _touch(out, 2)
    assert eng.run([unit])[0].reason.startswith("output changed since its marker")
    assert len(calls) == 3 and out.read_text() == "B"


def test_a_marker_without_content_hashes_goes_by_mtime(tmp_path):
    calls = []
    unit, inp, _ = _unit(tmp_path, calls)
    ws = tmp_path / "ws"
    StepEngine(ws, "demo").run([unit])
    mp = ws / ".sgpose/steps/demo/u1.done.json"
    marker = json.loads(mp.read_text())
    del marker["content_sha256"]                # as markers written before they held one
    mp.write_text(json.dumps(marker))
    _touch(inp)
    assert StepEngine(ws, "demo").run([unit])[0].reason == "inputs changed"


def test_interrupt_leaves_no_marker_and_no_partial_output(tmp_path):
    calls = []
    ws = tmp_path / "ws"
    good, _, out = _unit(tmp_path, calls)
    StepEngine(ws, "demo").run([good])
    marker = ws / ".sgpose/steps/demo/u1.done.json"
    marker.unlink()
    bad, _, _ = _unit(tmp_path, calls, fail=True)
    with pytest.raises(KeyboardInterrupt):
        StepEngine(ws, "demo").run([bad])
    assert not marker.exists()
    assert out.read_text() == "A"                         # old complete output kept
    assert not (out.parent / "partial.txt").exists()
    assert not any(".sgpose-tmp" in p.name for p in out.parent.parent.iterdir())
    # The next run resumes and completes.
    assert StepEngine(ws, "demo").run([good])[0].status == "done" and marker.exists()


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    p = tmp_path / "f.json"
    atomic_write_text(p, "old")
    import os
    monkeypatch.setattr(os, "replace", lambda *a: (_ for _ in ()).throw(OSError("disk")))
    with pytest.raises(OSError):
        atomic_write_text(p, "new")
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["f.json"]


@dataclass
class _Cfg:
    n: int = 10
    strategy: str = "uniform"
    min_visib: float = 0.9
    flag: bool = False


def test_config_precedence_cli_env_toml_defaults(tmp_path, monkeypatch):
    ws = tmp_path
    assert resolve("select-views", _Cfg(), {}, ws) == _Cfg()
    (ws / "sgpose.toml").write_text('[select-views]\nn = 5\nstrategy = "random"\nflag = true\n')
    assert resolve("select-views", _Cfg(), {}, ws) == _Cfg(n=5, strategy="random", flag=True)
    monkeypatch.setenv("SGPOSE_SELECT_VIEWS_N", "7")
    monkeypatch.setenv("SGPOSE_SELECT_VIEWS_MIN_VISIB", "0.5")
    c = resolve("select-views", _Cfg(), {}, ws)
    assert (c.n, c.strategy, c.min_visib) == (7, "random", 0.5)
    c = resolve("select-views", _Cfg(), {"n": 3}, ws)
    assert (c.n, c.strategy) == (3, "random")
    (ws / "sgpose.toml").write_text('[select-views]\nbogus = 1\n')
    from sgpose_cli.errors import InvalidInputError
    with pytest.raises(InvalidInputError, match="bogus"):
        resolve("select-views", _Cfg(), {}, ws)
    (ws / "sgpose.toml").write_text('[select-views]\nn = "many"\n')
    with pytest.raises(InvalidInputError, match=r"select-views\.n.*expected int, got 'many'"):
        resolve("select-views", _Cfg(), {}, ws)
    (ws / "sgpose.toml").write_text('[select-views]\nmin_visib = 1\nflag = 1\n')
    with pytest.raises(InvalidInputError, match=r"select-views\.flag"):
        resolve("select-views", _Cfg(), {}, ws)
    (ws / "sgpose.toml").write_text('[select-views]\nmin_visib = 1\n')   # an int is a float
    c = resolve("select-views", _Cfg(), {}, ws)
    assert c.min_visib == 0.5 and isinstance(c.min_visib, float)   # the environment still wins
    monkeypatch.delenv("SGPOSE_SELECT_VIEWS_MIN_VISIB")
    c = resolve("select-views", _Cfg(), {}, ws)
    assert c.min_visib == 1.0 and isinstance(c.min_visib, float)


def _lists(d: dict) -> dict:
    """Tuples as TOML reads them back (lists), through nested config groups."""
    return {k: _lists(v) if isinstance(v, dict) else list(v) if isinstance(v, tuple) else v
            for k, v in d.items()}


def test_templates_match_code_defaults(tmp_path):
    """templates/*.toml document exactly the defaults the code uses."""
    import dataclasses
    import tomllib
    from pathlib import Path

    from sgpose_cli.example.make_example import ExampleConfig
    from sgpose_cli.meshrender.dataset_masks import MasksConfig
    from sgpose_cli.recon.config import preset
    from sgpose_cli.views.select import SelectViewsConfig
    root = Path(__file__).resolve().parents[1] / "templates"
    for step, cfg in [("select-views", SelectViewsConfig()), ("masks", MasksConfig()),
                      ("make-example", ExampleConfig()), ("reconstruct", preset("cpu")),
                      ("reconstruct-gpu", preset("gpu"))]:
        data = tomllib.loads((root / f"{step}.toml").read_text())[step]
        want = _lists(dataclasses.asdict(cfg))
        assert data == want, step
    # and each template, copied into a workspace, passes the type checks of resolve()
    for step, cfg in [("select-views", SelectViewsConfig()), ("masks", MasksConfig()),
                      ("make-example", ExampleConfig()), ("reconstruct", preset("cpu"))]:
        ws = tmp_path / step
        ws.mkdir()
        (ws / "sgpose.toml").write_text((root / f"{step}.toml").read_text())
        got = dataclasses.asdict(resolve(step, cfg, {}, ws))
        assert got == dataclasses.asdict(cfg), step
