"""When each part of the training runs. Every milestone is a fraction of the run (`cfg.at`), so
the paper's 30k schedule and the 3k CPU preset have one shape.

| pass            | after iteration it, when                                                  |
|-----------------|---------------------------------------------------------------------------|
| densify         | at(densify_from) < it < at(densify_until), every densify_every            |
| opacity_reset   | every at(opacity_reset_every) before densification's last 2 intervals     |
| warp            | it == at(warp_at)                                                         |
| floater_prune   | it == at(f) for f in prune_at                                             |
| interior_prune  | it == at(f) for f in interior_at                                          |
| hull_prune      | the last iteration (hull_prune on)                                        |
| hidden_prune    | the last iteration                                                        |

L_geo starts at at(geo_from), L_normal at at(normal_from); the SH degree rises every
at(sh_every); synthetic views are drawn up to at(warp_until) with probability warp_share.
"""

from __future__ import annotations

import numpy as np

from sgpose_cli.recon.config import ReconConfig


def sh_degree(cfg: ReconConfig, it: int) -> int:
    """Active SH degree at iteration `it`."""
    return min(cfg.optim.sh_degree, it // cfg.at(cfg.optim.sh_every))


def _reset_interval(cfg: ReconConfig) -> int:
    """Iterations between opacity resets (0 = none)."""
    every = cfg.densify.opacity_reset_every
    return cfg.at(every) if every > 0 else 0


def prune_transparent(cfg: ReconConfig, it: int) -> bool:
    """Whether a densification at `it` prunes transparent surfels: not in the first interval
    after an opacity reset (the reset surfels need steps to climb back over the cut)."""
    reset, d = _reset_interval(cfg), cfg.densify
    if not reset:
        return True
    since = it % reset
    return it < reset or since == 0 or since > d.densify_every


def due(cfg: ReconConfig, it: int) -> list[str]:
    """The passes that run after the optimiser step of iteration `it`, in this order."""
    d, w, p = cfg.densify, cfg.warping, cfg.pruning
    reset = _reset_interval(cfg)
    rows = [
        ("densify", cfg.at(d.densify_from) < it < cfg.at(d.densify_until)
         and it % d.densify_every == 0),
        ("opacity_reset", bool(reset) and it < cfg.at(d.densify_until) - 2 * d.densify_every
         and it % reset == 0 and reset >= 3 * d.densify_every),
        ("warp", w.warp and it == cfg.at(w.warp_at)),
        ("floater_prune", p.prune and any(it == cfg.at(f) for f in p.prune_at)),
        ("interior_prune", p.interior_prune and any(it == cfg.at(f) for f in p.interior_at)),
        ("hull_prune", p.hull_prune and it == cfg.iterations),
        ("hidden_prune", it == cfg.iterations),
    ]
    return [name for name, on in rows if on]


def uses_warp(cfg: ReconConfig, it: int, have_views: bool, rng: np.random.Generator) -> bool:
    """Whether iteration `it` trains on a synthetic view; `rng` is drawn from only when
    synthetic views exist and it is within warp_until (the draws that follow depend on it)."""
    return (have_views and it <= cfg.at(cfg.warping.warp_until)
            and rng.random() < cfg.warping.warp_share)
