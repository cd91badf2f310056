"""`refine_pose`: one instance's refinement, RGB-D where the observation has depth (ICP on each
hypothesis first), then the RGB render-and-compare (`rgb.refine_rgb`) from the hypotheses."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from sgpose_cli.refine.config import RefineConfig
from sgpose_cli.refine.icp import refine_icp
from sgpose_cli.refine.render import SurfelTensors
from sgpose_cli.refine.rgb import Observation, Refined, refine_rgb


def refine_pose(s: SurfelTensors, obs: Observation, hypotheses: list[tuple[np.ndarray,
                np.ndarray]], cfg: RefineConfig, use_depth: bool = False) -> Refined:
    """The refined pose (R, t m) of an instance from its hypotheses (R, t m), with the time
    of every stage in `seconds`; `use_depth`: ICP on the observation's depth first, then the
    depth as a residual of the render-and-compare (else the depth is not read)."""
    t0 = time.perf_counter()
    if not use_depth:
        obs = replace(obs, depth=None)
    elif obs.depth is not None:
        icp = [(r.R, r.t) for r in (refine_icp(s, obs, R, t, cfg) for R, t in hypotheses)
               if np.isfinite(r.cost)]
        # with a mask the starts stay hypotheses beside ICP's poses: ICP can run off to a wrong
        # fit of the surface, which the silhouette then tells apart; without one the starts'
        # cost is no guide (a pose off the object sees background)
        hypotheses = icp + list(hypotheses) if obs.masked else icp or hypotheses
    out = refine_rgb(s, obs, hypotheses, cfg)
    out.seconds = time.perf_counter() - t0
    return out


@dataclass
class Refiner:
    """What refining a network's estimates needs: the object Gaussians and the config."""

    objects: dict[int, SurfelTensors]
    cfg: RefineConfig
