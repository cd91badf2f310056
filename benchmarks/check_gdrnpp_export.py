"""How GDRNPP's readers see an export: each model PLY's binary check (with chardet's guess)
and whether every XYZ crop and fps_points.pkl unpickle with numpy 1.23's module names
(re-implementations in tests/gdrnpp_readers.py). Baselines from the same files: each point
cloud re-written without its alpha byte (the layout before it), and a crop pickled as plain
numpy 2 pickles it (the writer before the portable one):
`python benchmarks/check_gdrnpp_export.py --export demo_ws/bop/example`."""

from __future__ import annotations

import argparse
import pickle
import sys
import tempfile
from pathlib import Path

import numpy as np

import _common  # noqa: F401  (puts the repository on sys.path)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from gdrnpp_readers import Numpy1Unpickler, is_binary  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--export", type=Path, required=True, help="WORKSPACE/bop/NAME")
    a = ap.parse_args()
    try:
        import chardet
        guess = lambda b: chardet.detect(b)["encoding"]  # noqa: E731
        print(f"chardet {chardet.__version__}")
    except ImportError:
        guess = lambda b: "(no chardet)"  # noqa: E731
    for p in sorted(a.export.glob("models*/*.ply")):
        head = p.read_bytes()[:1024]
        binary = b"format binary" in head
        ok = is_binary(p) == binary
        print(f"{str(p):60s} written {'binary' if binary else 'ascii':6s} "
              f"is_binary={is_binary(p)!s:5s} chardet={guess(head)} {'ok' if ok else 'WRONG'}")
    with tempfile.TemporaryDirectory() as tmp:
        for p in sorted(a.export.glob("models/*.ply")):
            print(f"  baseline, {p.name} without alpha: is_binary={is_binary(no_alpha(p, tmp))}")
    pkls = sorted(a.export.glob("*/xyz_crop/*/*.pkl")) + \
        sorted(a.export.glob("xyz_crop/*/*/*.pkl")) + sorted(a.export.glob("models/fps_points.pkl"))
    bad = []
    for p in pkls:
        try:
            Numpy1Unpickler(p.read_bytes()).load()
        except Exception as e:                       # noqa: BLE001 - reported, not raised
            bad.append(f"{p}: {e}")
    print(f"pickles: {len(pkls)}, {len(bad)} fail under numpy 1.x module names")
    for b in bad[:5]:
        print("  " + b)
    if pkls:
        plain = pickle.dumps(pickle.loads(pkls[0].read_bytes()), protocol=4)
        try:
            Numpy1Unpickler(plain).load()
            verdict = "loads"
        except Exception as e:                       # noqa: BLE001 - the baseline's failure
            verdict = f"fails ({e})"
        print(f"  baseline, {pkls[0].name} as numpy {np.__version__} pickles it: {verdict}")


def no_alpha(ply: Path, tmp: str) -> Path:
    """A copy of an exported point cloud without its trailing `alpha` byte per vertex."""
    raw = ply.read_bytes()
    end = raw.find(b"end_header\n") + len(b"end_header\n")
    head = raw[:end].replace(b"property uchar alpha\n", b"")
    n = int(next(ln.split()[-1] for ln in head.split(b"\n") if ln.startswith(b"element vertex")))
    body = np.frombuffer(raw[end:], np.uint8).reshape(n, -1)[:, :-1]
    out = Path(tmp) / ply.name
    out.write_bytes(head + body.tobytes())
    return out


if __name__ == "__main__":
    main()
