"""Config resolution: CLI > environment (SGPOSE_<STEP>_<KEY>) > `sgpose.toml` > defaults.

Each step declares its defaults as a dataclass; the resolved values are saved with every run
(nerfstudio dumps `config.yml` the same way) in `<ws>/.sgpose/runs/<time>_<step>/config.toml`.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any

from sgpose_cli.errors import InvalidInputError
from sgpose_cli.steps.atomic import atomic_write_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def env_name(step: str, key: str) -> str:
    """Environment variable of a step option: SGPOSE_SELECT_VIEWS_N for select-views.n."""
    return "SGPOSE_" + f"{step}_{key}".upper().replace("-", "_")


def load_workspace_toml(workspace: Path) -> dict[str, Any]:
    """The workspace's `sgpose.toml` as a dict (empty when absent)."""
    path = Path(workspace) / "sgpose.toml"
    if not path.is_file():
        return {}
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise InvalidInputError(path, f"malformed TOML: {e}") from None


def _coerce(value: str, like: Any, origin: str) -> Any:
    """Parse an environment string into the type of the default value."""
    try:
        if isinstance(like, bool):
            if value.lower() in ("1", "true", "yes", "on"):
                return True
            if value.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(value)
        if isinstance(like, int):
            return int(value)
        if isinstance(like, float):
            return float(value)
    except ValueError:
        raise InvalidInputError(None, f"{origin}={value!r} is not a valid "
                                      f"{type(like).__name__}") from None
    return value


def _fits(value: Any, like: Any) -> bool:
    """Whether a TOML value has the type of the default (an int is a valid float)."""
    if like is None:
        return True
    if isinstance(like, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(like, bool)
    if isinstance(like, float):
        return isinstance(value, (int, float))
    if isinstance(like, (list, tuple)):
        return isinstance(value, list)
    return isinstance(value, type(like))


def resolve(step: str, defaults: Any, cli_values: dict[str, Any], workspace: Path) -> Any:
    """A copy of the `defaults` dataclass with toml, environment and CLI values applied."""
    values = dataclasses.asdict(defaults)
    table = load_workspace_toml(workspace).get(step, {})
    fields = {f.name for f in dataclasses.fields(defaults)}
    for k, v in table.items():
        key = k.replace("-", "_")
        if key not in fields:
            raise InvalidInputError(Path(workspace) / "sgpose.toml", "unknown option",
                                    key=f"{step}.{k}")
        like = values[key]
        if not _fits(v, like):
            raise InvalidInputError(Path(workspace) / "sgpose.toml",
                                    f"expected {type(like).__name__}, got {v!r}",
                                    key=f"{step}.{k}")
        values[key] = (float(v) if isinstance(like, float) else
                       tuple(v) if isinstance(like, tuple) else v)
    for key in fields:
        name = env_name(step, key)
        if name in os.environ:
            values[key] = _coerce(os.environ[name], getattr(defaults, key), name)
    for key, v in cli_values.items():
        if key in fields:
            values[key] = v
    return dataclasses.replace(defaults, **values)


def to_toml(table: str, values: dict[str, Any]) -> str:
    """A one-table TOML document of scalars and lists (enough for step configs)."""
    def fmt(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if v is None:
            return '""'
        return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'
    lines = [f"[{table}]"] + [f"{k} = {fmt(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def save_run_config(workspace: Path, step: str, config: Any, extra: dict[str, Any] | None = None
                    ) -> Path:
    """Write the resolved config of this run under `.sgpose/runs/`; returns its path."""
    stamp = time.strftime("%Y%m%d-%H%M%S") + f"-{os.getpid()}"
    path = Path(workspace) / ".sgpose" / "runs" / f"{stamp}_{step}" / "config.toml"
    values = dict(config) if isinstance(config, dict) else dataclasses.asdict(config)
    if extra:
        values.update(extra)
    atomic_write_text(path, to_toml(step, values))
    return path
