"""The SGPose training loop: one iteration renders a given (or, after the warp milestone, a
synthetic) view, takes the loss of `objective.py`, steps Adam, and runs the passes that
`schedule.due` names; checkpoints (`checkpoint.py`) make an interrupted run resume bit for bit.
On a CUDA device the iterations render with the PyTorch rasterizer there; the passes (densify,
prune, warp: every 100 iterations or more) run on the CPU copy, as on a CPU run."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sgpose_cli.recon import checkpoint, losses, prune_passes, schedule
from sgpose_cli.recon.config import ReconConfig
from sgpose_cli.recon.data import View
from sgpose_cli.recon.init import carve_box, cuboid_points
from sgpose_cli.recon.model import Surfels
from sgpose_cli.recon.objective import step_loss
from sgpose_cli.recon.render import render, tensor
from sgpose_cli.recon.warp import warp_from_model


def camera_extent(views: list[View]) -> float:
    """2DGS `getNerfppNorm`: 1.1 x the largest distance of a camera centre from their mean."""
    C = np.stack([-v.R.T @ v.t for v in views])
    return float(1.1 * np.linalg.norm(C - C.mean(0), axis=1).max())


def mean_colour(views: list[View]) -> np.ndarray:
    """(3,) mean colour of the given views' masked pixels: every initial surfel's colour."""
    return np.mean([v.image[v.mask].mean(0) for v in views], 0)


class Trainer:
    """The state of one object's reconstruction: model, views, iteration, log and events."""

    def __init__(self, views: list[View], cfg: ReconConfig, ckpt_dir: Path | None = None,
                 seed_points: Callable[[], np.ndarray] | None = None,
                 device: torch.device | str = "cpu", backend: str = "auto"):
        """Resume from ckpt_dir's checkpoint of this config, or start from `seed_points()`
        (m, object frame; default: the paper's random points in the box carved from the
        masks). The iterations run on device with the rasterizer backend (auto: numba for
        the CPU, torch for CUDA)."""
        self.views, self.cfg = views, cfg
        self.dev, self.backend = torch.device(device), backend
        self.ckpt = None if ckpt_dir is None else Path(ckpt_dir) / checkpoint.CKPT_NAME
        self.lo, self.hi = carve_box(views, cfg.seeding.carve_grid, cfg.seeding.carve_margin)
        self.size = float(np.linalg.norm(self.hi - self.lo))      # object scale (m)
        self.extent = camera_extent(views)
        st = checkpoint.load(self.ckpt, cfg)
        if st is not None:
            self.model = Surfels.from_state(st["model"], cfg)
            self.it, self.elapsed = st["it"], st["elapsed"]
            self.log, self.events, self.warp_views = st["log"], st["events"], st["warp"]
            return
        self.it, self.elapsed = 0, 0.0
        self.log: list[dict] = []
        self.events: list[dict] = []
        self.warp_views: list[View] = []
        pts = (seed_points() if seed_points is not None else
               cuboid_points(self.lo, self.hi, cfg.seeding.n_init,
                             np.random.default_rng(cfg.seed)))
        rgb = np.tile(mean_colour(views), (len(pts), 1))
        self.model = Surfels.from_points(pts, rgb, cfg, self.extent,
                                         torch.Generator().manual_seed(cfg.seed))

    def degree(self, it: int | None = None) -> int:
        """Active SH degree at iteration `it` (default: the current one)."""
        return schedule.sh_degree(self.cfg, self.it if it is None else it)

    def save(self) -> None:
        """Checkpoint the run (no-op without a checkpoint folder)."""
        if self.ckpt is not None:
            checkpoint.save(self.ckpt, self.cfg, self.it, self.elapsed, self.model.state_dict(),
                            self.log, self.events, self.warp_views)

    def step(self, it: int) -> dict:
        """One iteration: a given view, or (after the warp milestone) a synthetic one."""
        cfg, m = self.cfg, self.model
        rng = np.random.default_rng([cfg.seed, it])
        m.set_means_lr(it)
        use_warp = schedule.uses_warp(cfg, it, bool(self.warp_views), rng)
        view = (self.warp_views[rng.integers(len(self.warp_views))] if use_warp
                else self.views[rng.integers(len(self.views))])
        m.to(self.dev)
        md = torch.zeros(len(m), 2, requires_grad=True, device=self.dev)
        # Outside the mask the target shows a random colour each iteration (the render uses the
        # same background): alpha must then follow the mask even where the object is as dark as
        # a black background would be.
        bg = (tensor(rng.random(3)) if cfg.loss.random_background and not use_warp
              else tensor(np.zeros(3))).to(self.dev)
        out = render(m, view, self.degree(it), means2d=md, background=bg, backend=self.backend)
        mask = tensor(view.mask).to(self.dev)
        tgt = tensor(view.image).to(self.dev) + (1.0 - mask)[..., None] * bg
        loss, terms = step_loss(out, tgt, mask, tensor(view.ignore).to(self.dev), use_warp,
                                cfg, it)
        m.opt.zero_grad(set_to_none=True)
        loss.backward()
        h, w = view.mask.shape
        if not use_warp or cfg.warping.warp_densify:
            m.add_stats(md.grad, out["radii"], w, h)
        m.opt.step()
        rec = {"it": it, "loss": float(loss.detach()), "warp": use_warp, "surfels": len(m), **terms}
        if not use_warp:
            rec["psnr"] = losses.psnr(out["rgb"].detach(), tgt, mask > 0.5)
        return rec

    def run_pass(self, name: str, it: int) -> None:
        """Run one scheduled pass after iteration `it` and record it in the events."""
        cfg, m, views = self.cfg, self.model.to("cpu"), self.views
        ev: dict = {}
        if name == "densify":
            gen = torch.Generator().manual_seed(cfg.seed * 1000003 + it)
            ev = m.densify_and_prune(self.size, it, gen, max(views[0].mask.shape),
                                     prune_transparent=schedule.prune_transparent(cfg, it))
        elif name == "opacity_reset":
            m.reset_opacity()
        elif name == "warp":
            rng = np.random.default_rng([cfg.seed, it, 7])
            self.warp_views = warp_from_model(m, views, cfg, self.degree(it), self.size, rng)
            ev = {"views": len(self.warp_views)}
        elif name == "floater_prune":
            ev = {"pruned": prune_passes.prune_floaters(m, views, cfg, self.degree(it))}
        elif name == "interior_prune":
            ev = {"pruned": prune_passes.prune_interior(m, views, cfg, self.degree(it),
                                                        self.size)}
        elif name == "hull_prune":
            ev = {"pruned": prune_passes.prune_outside_hull(m, views, cfg)}
        elif name == "hidden_prune":
            ev = {"pruned": prune_passes.prune_hidden(m, views, cfg)}
        if name != "opacity_reset" and name != "warp":
            ev["surfels"] = len(m)
        self.events.append({"it": it, "event": name, **ev})

    def train(self, progress: Callable[[dict], None] | None = None) -> None:
        """Run (or resume) to cfg.iterations; checkpoints every cfg.checkpoint_every."""
        cfg = self.cfg
        while self.it < cfg.iterations:
            it = self.it + 1
            t0 = time.perf_counter()
            rec = self.step(it)
            due = schedule.due(cfg, it)
            for name in due:
                if name not in ("hull_prune", "hidden_prune"):
                    self.run_pass(name, it)
            self.elapsed += time.perf_counter() - t0
            self.it = it
            rec["time_s"] = self.elapsed
            if it % cfg.log_every == 0 or it == cfg.iterations:
                self.log.append(rec)
            if progress:
                progress(rec)
            for name in due:    # after training: they change no logged record
                if name in ("hull_prune", "hidden_prune"):
                    self.run_pass(name, it)
            if it % cfg.checkpoint_every == 0 or it == cfg.iterations:
                self.save()
        self.model.to("cpu")     # what the caller writes and scores
