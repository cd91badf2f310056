"""Object symmetries from `models_info.json`, expanded as bop_toolkit does it."""

from __future__ import annotations

from typing import Any

import numpy as np

from sgpose_cli.geometry.rotations import axis_angle_matrix

# bop_toolkit eval scripts discretise continuous symmetries with this step: the largest arc,
# as a fraction of the diameter, that the point farthest from the axis travels between two
# consecutive rotations (ceil(pi / step) rotations: 315 at 0.01).
MAX_SYM_DISC_STEP = 0.01
# Training (the point-matching loss takes a minimum over the set per ROI) discretises the same
# set coarser: ceil(pi / (pi / 36)) = 36 rotations, one every 10 deg.
TRAIN_SYM_DISC_STEP = np.pi / 36


def symmetry_transformations(model_info: dict[str, Any],
                             max_sym_disc_step: float = MAX_SYM_DISC_STEP
                             ) -> list[dict[str, np.ndarray]]:
    """All symmetry transformations {R (3x3), t (3x1, mm)} of an object, identity included.

    bop_toolkit `misc.get_symmetry_transformations`: the identity plus each discrete 4x4;
    each continuous symmetry becomes ceil(pi / step) rotations of 2 pi / n about its axis
    (i = 0..n-1, so the identity is among them) with t = -R offset + offset; every continuous
    element is composed with every discrete one: R = Rc Rd, t = Rc td + tc.
    """
    disc = [{"R": np.eye(3), "t": np.zeros((3, 1))}]
    for sym in model_info.get("symmetries_discrete", []) or []:
        T = np.asarray(sym, dtype=np.float64).reshape(4, 4)
        disc.append({"R": T[:3, :3], "t": T[:3, 3].reshape(3, 1)})
    cont = []
    for sym in model_info.get("symmetries_continuous", []) or []:
        axis = np.asarray(sym["axis"], dtype=np.float64)
        offset = np.asarray(sym["offset"], dtype=np.float64).reshape(3, 1)
        n = int(np.ceil(np.pi / max_sym_disc_step))
        step = 2.0 * np.pi / n
        for i in range(n):
            R = axis_angle_matrix(i * step, axis)
            cont.append({"R": R, "t": -R @ offset + offset})
    if not cont:
        return disc
    return [{"R": c["R"] @ d["R"], "t": c["R"] @ d["t"] + c["t"]} for d in disc for c in cont]


def stack_symmetries(syms: list[dict[str, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Symmetries as arrays (S,3,3) and (S,3) for vectorised error computation."""
    return (np.stack([s["R"] for s in syms]),
            np.stack([np.asarray(s["t"]).reshape(3) for s in syms]))


def symmetry_rotations(model_info: dict[str, Any], max_sym_disc_step: float = MAX_SYM_DISC_STEP
                       ) -> np.ndarray:
    """(S,3,3) the rotations of `symmetry_transformations` (identity first), the one symmetry
    set of training and evaluation; training passes TRAIN_SYM_DISC_STEP. The translations are
    left out: the point-matching loss compares rotated model points only."""
    return stack_symmetries(symmetry_transformations(model_info, max_sym_disc_step))[0]
