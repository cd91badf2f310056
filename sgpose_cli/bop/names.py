"""LINEMOD object names <-> BOP object ids (GDRNPP `ref/lm_full.py::id2obj`)."""

from __future__ import annotations

import re

LM_ID2NAME: dict[int, str] = {
    1: "ape", 2: "benchvise", 3: "bowl", 4: "camera", 5: "can", 6: "cat", 7: "cup",
    8: "driller", 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron",
    14: "lamp", 15: "phone",
}
LM_NAME2ID: dict[str, int] = {v: k for k, v in LM_ID2NAME.items()}

# bop_toolkit dataset_params.py: objects scored with ADI instead of ADD.
SYMMETRIC_OBJ_IDS: dict[str, list[int]] = {"lm": [3, 7, 10, 11], "lmo": [10, 11]}

_OBJ_RE = re.compile(r"^obj_(\d+)$")


def resolve_obj(name: str | int, names: dict[str, int] | None = None) -> int:
    """Object id from a name, `1` or `obj_000001`. Names come from `names` alone (a dataset's
    own, see `bop.dataset.dataset_obj_names`); without it, from the LINEMOD table."""
    if isinstance(name, int):
        return name
    s = str(name).strip().lower()
    if s.isdigit():
        return int(s)
    m = _OBJ_RE.match(s)
    if m:
        return int(m.group(1))
    table = LM_NAME2ID if names is None else {k.lower(): v for k, v in names.items()}
    if s in table:
        return table[s]
    defined = ", ".join(sorted(table)) if table else "none (it has no dataset_info.json)"
    raise ValueError(f"unknown object {name!r}: the dataset's names are {defined}; or give an "
                     "id such as 1 or obj_000001")


# Known BOP datasets without a dataset_info.json, by their root folder's name: their names.
KNOWN_DATASET_NAMES: dict[str, dict[str, int]] = {"lm": LM_NAME2ID, "lmo": LM_NAME2ID}


def obj_unit(obj_id: int) -> str:
    """Canonical unit and folder name of an object: `obj_000001`."""
    return f"obj_{obj_id:06d}"


def obj_label(obj_id: int, extra_names: dict[int, str] | None = None) -> str:
    """Human name of an object for tables: the dataset's own name, then the LM name, then the id."""
    if extra_names and obj_id in extra_names:
        return extra_names[obj_id]
    return LM_ID2NAME.get(obj_id, str(obj_id))


_PLAIN_RE = re.compile(r"^[A-Za-z0-9_-]+$")


def check_plain_name(value: str, option: str) -> str:
    """value when it is a plain name (letters, digits, `_`, `-`), the only kind a split,
    dataset or unit folder may have (a `/` or `..` would write outside the workspace);
    UsageError (exit 2) naming the option otherwise."""
    from sgpose_cli.errors import UsageError
    if not isinstance(value, str) or not _PLAIN_RE.match(value):
        raise UsageError(f"{option} {value!r}: use a plain name (letters, digits, _ and -)")
    return value
