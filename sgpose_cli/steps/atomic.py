"""Atomic file and folder writes: write to a temporary name in the same folder, then rename."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

TMP_TAG = ".sgpose-tmp"


def _umask() -> int:
    """The process umask (read by setting it and putting it back)."""
    old = os.umask(0o022)
    os.umask(old)
    return old


def file_mode() -> int:
    """The mode a new file gets from open(): 0o666 less the umask (mkstemp would give 0600)."""
    return 0o666 & ~_umask()


def dir_mode() -> int:
    """The mode a new folder gets from mkdir(): 0o777 less the umask (mkdtemp gives 0700)."""
    return 0o777 & ~_umask()


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` so that readers see either the old file or the whole new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_TAG, dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Atomic text write (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Build a folder under a temporary name and rename it into place on success.

    An existing folder at `path` is replaced only once the new one is complete; on any
    exception (Ctrl-C included) the temporary folder is removed and `path` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=TMP_TAG, dir=path.parent))
    try:
        os.chmod(tmp, dir_mode())
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old{TMP_TAG}")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)


def find_tmp(folder: str | Path, max_depth: int = 4) -> list[Path]:
    """Leftovers of interrupted atomic writes under `folder`, at most max_depth levels down
    (not inside another leftover)."""
    out: list[Path] = []
    root = Path(folder)
    for dirpath, dirnames, filenames in os.walk(root):
        depth = len(Path(dirpath).relative_to(root).parts)
        for name in dirnames + filenames:
            if name.endswith(TMP_TAG):
                out.append(Path(dirpath) / name)
        dirnames[:] = [d for d in dirnames if not d.endswith(TMP_TAG) and depth < max_depth
                       and d not in (".venv", ".git", "__pycache__")]
    return sorted(out)


def stale_tmp_of(path: str | Path, levels: int = 3) -> list[Path]:
    """Temporaries an interrupted atomic write of `path` or of one of its `levels` nearest
    folders left beside them (`.<name>.*.sgpose-tmp`), and, when `path` is a folder, those of
    its own files."""
    path = Path(path)
    found: list[Path] = []
    for p in [path, *list(path.parents)[:levels]]:
        if p.parent.is_dir():
            found += sorted(p.parent.glob(f".{p.name}.*{TMP_TAG}"))
    if path.is_dir():
        found += sorted(path.glob(f".*{TMP_TAG}"))
    return list(dict.fromkeys(found))


def sweep_tmp(paths: list[Path]) -> list[Path]:
    """Remove the stale temporaries of writes to `paths` (stale_tmp_of); returns them."""
    found = list(dict.fromkeys(t for p in paths for t in stale_tmp_of(p)))
    for p in found:
        _remove(p)
    return found
