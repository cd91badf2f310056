"""Error types that map to the CLI's exit codes (1 runtime, 2 usage, 3 invalid input data)."""

from __future__ import annotations

from pathlib import Path


class SgposeError(Exception):
    """A runtime failure that the CLI reports in one line with exit code 1."""

    exit_code = 1


class UsageError(SgposeError):
    """A bad command-line value found after parsing (an option the config checks refuse):
    exit code 2, like click's own usage errors."""

    exit_code = 2


class InvalidInputError(SgposeError):
    """Bad input data (a BOP file, a results file, a views file): exit code 3.

    The message names the file and, where there is one, the key or line.
    """

    exit_code = 3

    def __init__(self, path: str | Path | None, message: str, key: str | None = None,
                 line: int | None = None):
        self.path = None if path is None else str(path)
        self.key = key
        self.line = line
        where = self.path or "<input>"
        if line is not None:
            where += f":{line}"
        if key is not None:
            where += f": key {key!r}"
        super().__init__(f"{where}: {message}")
