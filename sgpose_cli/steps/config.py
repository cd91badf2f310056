"""Config resolution: CLI > environment (SGPOSE_<STEP>_<KEY>) > `sgpose.toml` > defaults.

Each step declares its defaults as a dataclass, optionally of nested group dataclasses (as
nerfstudio's configs); a leaf's name is its key everywhere (toml, environment, CLI), so leaf
names are unique across groups. The resolved values are saved with every run (nerfstudio dumps
`config.yml` the same way) in `<ws>/.sgpose/runs/<time>_<step>/config.toml`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from sgpose_cli.errors import InvalidInputError, UsageError
from sgpose_cli.steps.atomic import atomic_write_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def env_name(step: str, key: str) -> str:
    """Environment variable of a step option: SGPOSE_SELECT_VIEWS_N for select-views.n."""
    return "SGPOSE_" + f"{step}_{key}".upper().replace("-", "_")


def leaf_paths(cfg: Any, prefix: tuple[str, ...] = ()) -> dict[str, tuple[str, ...]]:
    """{leaf name: (group, ..., leaf)} of a (nested) config dataclass, in field order."""
    out: dict[str, tuple[str, ...]] = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out.update(leaf_paths(v, prefix + (f.name,)))
        else:
            out[f.name] = prefix + (f.name,)
    return out


def flat_values(cfg: Any) -> dict[str, Any]:
    """{leaf name: value} of a (nested) config dataclass."""
    out = {}
    for k, path in leaf_paths(cfg).items():
        v = cfg
        for p in path:
            v = getattr(v, p)
        out[k] = v
    return out


def with_values(cfg: Any, values: dict[str, Any]) -> Any:
    """A copy of `cfg` with leaves replaced by name, wherever their group is (KeyError for a
    name that is no leaf)."""
    paths = leaf_paths(cfg)
    unknown = [k for k in values if k not in paths]
    if unknown:
        raise KeyError(f"unknown option {unknown[0]!r}")
    return _replace(cfg, {paths[k]: v for k, v in values.items()})


def _replace(cfg: Any, by_path: dict[tuple[str, ...], Any]) -> Any:
    direct = {p[0]: v for p, v in by_path.items() if len(p) == 1}
    for g in {p[0] for p in by_path if len(p) > 1}:
        direct[g] = _replace(getattr(cfg, g), {p[1:]: v for p, v in by_path.items()
                                               if len(p) > 1 and p[0] == g})
    return dataclasses.replace(cfg, **direct)


def load_workspace_toml(workspace: Path) -> dict[str, Any]:
    """The workspace's `sgpose.toml` as a dict (empty when absent)."""
    path = Path(workspace) / "sgpose.toml"
    if not path.is_file():
        return {}
    try:
        return tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise InvalidInputError(path, f"not UTF-8 text ({e.reason} at byte {e.start})") from None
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
        if isinstance(like, tuple):   # "0.3,0.5" or "[0.3, 0.5]"
            items = [s.strip() for s in value.strip().strip("[]()").split(",") if s.strip()]
            return tuple(_coerce(s, like[0], origin) for s in items) if like else tuple(items)
    except ValueError:
        what = f"list of {type(like[0]).__name__}" if isinstance(like, tuple) and like else \
            type(like).__name__
        raise InvalidInputError(f"{origin}={value!r}", f"is not a valid {what}") from None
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
        return isinstance(value, list) and (not like or all(_fits(x, like[0]) for x in value))
    return isinstance(value, type(like))


def _toml_items(table: dict[str, Any], groups: set[str], step: str):
    """(leaf key, value, dotted key) of a step's table, flattening group sub-tables."""
    for k, v in table.items():
        key = k.replace("-", "_")
        if isinstance(v, dict) and key in groups:
            for k2, v2 in v.items():
                yield k2.replace("-", "_"), v2, f"{step}.{k}.{k2}"
        else:
            yield key, v, f"{step}.{k}"


def resolve_with_origins(step: str, defaults: Any, cli_values: dict[str, Any], workspace: Path
                         ) -> tuple[Any, dict[str, str]]:
    """The resolved config and, per leaf key set above the defaults, where it came from:
    'cli', 'env:NAME' or 'toml:step.key'."""
    defaults_flat = flat_values(defaults)
    values = dict(defaults_flat)
    origins: dict[str, str] = {}
    toml_path = Path(workspace) / "sgpose.toml"
    doc = load_workspace_toml(workspace)
    groups = {f.name for f in dataclasses.fields(defaults)
              if dataclasses.is_dataclass(getattr(defaults, f.name))}
    for key, v, dotted in _toml_items(doc.get(step, {}), groups, step):
        if key not in values:
            raise InvalidInputError(toml_path, "unknown option", key=dotted)
        like = values[key]
        if not _fits(v, like):
            raise InvalidInputError(toml_path, f"expected {type(like).__name__}, got {v!r}",
                                    key=dotted)
        values[key] = (float(v) if isinstance(like, float) else
                       tuple(float(x) if isinstance(like[0], float) else x for x in v)
                       if isinstance(like, tuple) and like else
                       tuple(v) if isinstance(like, tuple) else v)
        origins[key] = f"toml:{dotted}"
    for key in values:
        name = env_name(step, key)
        if name in os.environ:
            values[key] = _coerce(os.environ[name], defaults_flat[key], name)
            origins[key] = f"env:{name}"
    for key, v in cli_values.items():
        if key in values:
            values[key] = v
            origins[key] = "cli"
    return with_values(defaults, values), origins


def resolve(step: str, defaults: Any, cli_values: dict[str, Any], workspace: Path) -> Any:
    """A copy of the `defaults` dataclass with toml, environment and CLI values applied."""
    return resolve_with_origins(step, defaults, cli_values, workspace)[0]


def rule_problems(cfg: Any, rules: list[tuple[str, bool, str]]) -> list[tuple[str, str]]:
    """(key, "must be WANT, got VALUE") for each (key, ok, want) rule that fails, each key
    once (a config's `problems()` lists its rules this way)."""
    values = flat_values(cfg)
    out, seen = [], set()
    for key, ok, want in rules:
        if not ok and key not in seen:
            seen.add(key)
            out.append((key, f"must be {want}, got {values[key]!r}"))
    return out


def _finite_problems(cfg: Any) -> list[tuple[str, str]]:
    """Every float leaf (and float in a list) must be finite."""
    out = []
    for k, v in flat_values(cfg).items():
        vs = v if isinstance(v, tuple) else (v,)
        if any(isinstance(x, float) and not math.isfinite(x) for x in vs):
            out.append((k, f"must be a finite number, got {v!r}"))
    return out


def config_error(step: str, key: str, msg: str, origin: str | None, workspace: Path,
                 value: Any = None) -> Exception:
    """The error that names where a refused value came from: the option (exit 2), the
    environment variable or the sgpose.toml key (exit 3)."""
    if origin == "cli":
        return UsageError(f"invalid value for --{key.replace('_', '-')}: {msg}")
    if origin and origin.startswith("env:"):
        name = origin[4:]
        return InvalidInputError(f"{name}={os.environ.get(name, value)!r}", msg)
    if origin and origin.startswith("toml:"):
        return InvalidInputError(Path(workspace) / "sgpose.toml", msg, key=origin[5:])
    return InvalidInputError(f"{step} default {key}", msg)


# Tables sgpose.toml may hold: one per step (a misspelt one would be ignored silently).
STEP_TABLES = ("make-example", "masks", "select-views", "reconstruct", "eval",
               "render-occluded", "export-bop", "train-pose")


def toml_warnings(workspace: Path) -> list[str]:
    """Tables of sgpose.toml that no step reads, with the nearest step name."""
    import difflib

    out = []
    for name in load_workspace_toml(workspace):
        if name not in STEP_TABLES:
            near = difflib.get_close_matches(name.replace("_", "-"), STEP_TABLES, n=1)
            hint = f" (did you mean [{near[0]}]?)" if near else ""
            out.append(f"{Path(workspace) / 'sgpose.toml'}: table [{name}] is read by no step"
                       f"{hint}; its values are ignored")
    return out


def resolve_checked(step: str, defaults: Any, cli_values: dict[str, Any], workspace: Path,
                    log=None) -> Any:
    """`resolve`, then the config's own checks (`problems()`, where it has one) and finite
    floats; the first problem is raised naming the option, variable or toml key it came from.
    Tables of sgpose.toml that no step reads are reported through `log`."""
    if log is not None:
        for w in toml_warnings(workspace):
            log(f"warning: {w}")
    cfg, origins = resolve_with_origins(step, defaults, cli_values, workspace)
    probs = _finite_problems(cfg) + (cfg.problems() if hasattr(cfg, "problems") else [])
    for key, msg in probs[:1]:
        raise config_error(step, key, msg, origins.get(key), workspace,
                           flat_values(cfg).get(key))
    return cfg


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if v is None:
        return '""'
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def to_toml(table: str, values: dict[str, Any]) -> str:
    """A TOML document of one table of scalars and lists, with nested dicts (config groups) as
    sub-tables `[table.group]`."""
    lines = [f"[{table}]"] + [f"{k} = {_fmt(v)}" for k, v in values.items()
                              if not isinstance(v, dict)]
    for k, v in values.items():
        if isinstance(v, dict):
            lines += ["", *to_toml(f"{table}.{k}", v).rstrip("\n").split("\n")]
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
