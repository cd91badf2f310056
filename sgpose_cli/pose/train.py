"""Training of the pose network on an exported BOP dataset: AdamW with GDRNPP's flat-and-anneal
schedule, one class-aware model for the chosen objects, every iteration's samples drawn from
(seed, iteration) so a checkpoint resumes exactly; a validation curve on held-back synthetic
instances (ADD-0.1d against the reconstruction's points, Patch-PnP poses). On the CPU or a
CUDA device (bf16 autocast of the forward pass there, and on the CPU with `cpu_bf16`), in one
process or data-parallel under torchrun (`pose.distributed`)."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import TracebackType
from typing import Callable, Iterator

import cv2
import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel

from sgpose_cli import devices, torch_files
from sgpose_cli.bop import io
from sgpose_cli.errors import InvalidInputError, UsageError
from sgpose_cli.geometry.rotations import geodesic_deg
from sgpose_cli.pose import distributed
from sgpose_cli.pose.config import NEUTRAL, PoseConfig
from sgpose_cli.pose.data import (RoiBatch, RoiDataset, index_instances, load_models,
                                  real_backgrounds)
from sgpose_cli.pose.losses import gdrn_losses, predicted_pose
from sgpose_cli.pose.photometric import PhotometricStats, measure
from sgpose_cli.pose.net import GDRNet, NetShape


def lr_factor(it: int, cfg: PoseConfig) -> float:
    """Linear warm-up from 0.001, flat to flat_frac of the run, then cosine to 0."""
    if it < cfg.warmup:
        return 0.001 + (1 - 0.001) * it / max(1, cfg.warmup)
    start = cfg.flat_frac * cfg.iterations
    if it <= start:
        return 1.0
    return 0.5 * (1 + math.cos(math.pi * (it - start) / max(1.0, cfg.iterations - start)))


def ema_decay_at(n: int, cap: float) -> float:
    """The averaging decay after n updates: min(cap, (1 + n) / (10 + n)), the num_updates
    warm-up of TensorFlow's `tf.train.ExponentialMovingAverage`, so the first weights fade."""
    return min(cap, (1.0 + n) / (10.0 + n))


def averaged(net: torch.nn.Module, cap: float) -> AveragedModel:
    """An exponential moving average of net's parameters (`ema_decay_at`), torch's
    AveragedModel with a foreach update (its buffers follow net's)."""
    @torch.no_grad()
    def update(avg: list[torch.Tensor], cur: list[torch.Tensor], n: torch.Tensor) -> None:
        # one kernel over every tensor, as torch's own get_ema_multi_avg_fn
        torch._foreach_lerp_(avg, cur, 1.0 - ema_decay_at(int(n), cap))
    return AveragedModel(net, multi_avg_fn=update)


def net_shape(cfg: PoseConfig, n_classes: int) -> NetShape:
    """The network sizes of a config."""
    return NetShape(tuple(cfg.widths), cfg.head_ch, cfg.pnp_ch, tuple(cfg.fc), cfg.regions,
                    n_classes, cfg.in_res)


def hashed_config(cfg: PoseConfig) -> dict:
    """The values of cfg that a run's hashes hold: not where it computes (`devices.hashed`),
    nor the keys added later at their NEUTRAL value."""
    return devices.hashed(dataclasses.asdict(cfg), NEUTRAL)


def config_hash(cfg: PoseConfig, classes: list[int]) -> str:
    """Short sha256 of what a run computes (`hashed_config`) for classes."""
    blob = json.dumps([hashed_config(cfg), classes], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def add_recall(R_pred: np.ndarray, t_pred: np.ndarray, R: np.ndarray, t: np.ndarray,
               pts: np.ndarray, diameter: float) -> bool:
    """ADD < 0.1 d (m)."""
    d = np.linalg.norm((pts @ R_pred.T + t_pred) - (pts @ R.T + t), axis=1).mean()
    return bool(d < 0.1 * diameter)


def split_val(instances: list, cfg: PoseConfig) -> tuple[list, list]:
    """(training, held-back validation) instances: a val_frac share drawn with the seed."""
    order = np.random.default_rng(cfg.seed).permutation(len(instances))
    n_val = int(round(cfg.val_frac * len(instances)))
    return [instances[i] for i in order[n_val:]], [instances[i] for i in order[:n_val]]


def ckpt_file(out_dir: Path) -> Path:
    """The checkpoint a training run in out_dir resumes from."""
    return Path(out_dir) / "ckpt" / "last.pt"


class PoseTraining:
    """The state of one training run: data, network, optimiser, iteration and log."""

    def __init__(self, root: Path, out_dir: Path, cfg: PoseConfig, classes: list[int],
                 device: torch.device | str = "cpu", resume: bool = True):
        self.root, self.out, self.cfg, self.classes = Path(root), Path(out_dir), cfg, classes
        self.dev = distributed.rank_device(torch.device(device))
        if cfg.cpu_bf16 and self.dev.type == "cpu" and not devices.cpu_native_bf16():
            raise UsageError("cpu_bf16 = true: this CPU has no native bf16 arithmetic "
                             "(no avx512_bf16 or amx_bf16 flag), where bf16 runs slower than "
                             "float32; set it false")
        distributed.init(self.dev, cfg.batch)
        torch.set_num_threads(cfg.threads)
        cv2.setNumThreads(1)    # the loader thread's cv2 calls: no pool beside torch's threads
        xyz_root = io.BopDataset(self.root).xyz_root("train_pbr")
        if not xyz_root.is_dir():
            raise InvalidInputError(xyz_root,
                                    "missing: no XYZ crops (`sgpose export-bop` writes them)")
        self.models = load_models(self.root, classes, cfg.regions, seed=cfg.seed)
        syn = index_instances(self.root, ["train_pbr"], classes)
        if not syn:
            raise InvalidInputError(self.root / "train_pbr", f"no usable instance of "
                                                             f"{classes}")
        self.syn, self.val = split_val(syn, cfg)
        self.real = index_instances(self.root, ["train_real"], classes)
        self._datasets(cfg, classes)
        torch.manual_seed(cfg.seed)
        # channels-last: oneDNN's convolutions and GroupNorm run on NHWC without reordering
        # (12 % of a lite CPU step); the values agree to float rounding
        self.net = GDRNet(net_shape(cfg, len(classes))).to(self.dev,
                                                           memory_format=torch.channels_last)
        # fused: one kernel over every tensor (the per-tensor loop cost 14 ms of a 200 ms step)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr,
                                     weight_decay=cfg.weight_decay, fused=True)
        # the weights' moving average (cfg.ema_decay), a copy beside the trained network
        self.ema = averaged(self.net, cfg.ema_decay) if cfg.ema_decay > 0 else None
        self.it, self.elapsed, self.log, self.val_log = 0, 0.0, [], []
        self.ckpt = ckpt_file(self.out)
        self.set_aside: Path | None = None
        self.resumed_at = self._resume() if resume else 0
        self.train_net = self._parallel()
        self.points = {o: torch.as_tensor(m.points, dtype=torch.float32, device=self.dev)
                       for o, m in self.models.items()}
        self.syms = {o: torch.as_tensor(m.symmetries, dtype=torch.float32, device=self.dev)
                     for o, m in self.models.items()}

    def _datasets(self, cfg: PoseConfig, classes: list[int]) -> None:
        """The synthetic, real and validation ROI datasets; with `noise = "views"`, first the
        photometric statistics of the plain real and synthetic ROIs (`photometric`)."""
        real_bgs = real_backgrounds(self.root) if cfg.bg_real_ratio > 0 else None

        def mk(items: list, aug: bool, levels: np.ndarray | None = None) -> RoiDataset:
            return RoiDataset(self.root, items, self.models, classes, cfg.in_res, aug,
                              cfg.bg_prob, cfg.colour_prob, real_bgs, cfg.bg_real_ratio,
                              levels, cfg.jpeg_prob, cfg.loader_cache_mb if aug else 0.0,
                              cfg.visib_box)
        self.photometric: PhotometricStats | None = None
        levels = real_levels = None
        if cfg.noise == "views":
            if not self.real:
                raise InvalidInputError(self.root / "train_real", "noise = \"views\" needs "
                                        "real images (export-bop --include-real)", key="noise")
            self.photometric = measure(mk(self.real, False), mk(self.syn, False), seed=cfg.seed)
            levels = self.photometric.noise_levels()
            real_levels = np.zeros(1)       # the real ROIs have their own noise
        self.ds_syn, self.ds_real, self.ds_val = mk(self.syn, True, levels), \
            mk(self.real, True, real_levels), mk(self.val, False)

    def _parallel(self) -> torch.nn.Module:
        """The module the training steps call: the network, wrapped in DDP under torchrun."""
        if distributed.world()[1] <= 1:
            return self.net
        ids = [self.dev.index] if self.dev.type == "cuda" else None
        return torch.nn.parallel.DistributedDataParallel(self.net, device_ids=ids)

    def _resume(self) -> int:
        """The iteration of the checkpoint under this config, loaded (0 without one). A
        checkpoint of another config is renamed to last-<its hash>.pt (`set_aside`), so the
        fresh run's first save does not overwrite it."""
        if not self.ckpt.is_file():
            return 0
        st = torch_files.load(self.ckpt, "train-pose checkpoint")
        if st.get("hash") != config_hash(self.cfg, self.classes):
            if not distributed.is_main():
                return 0
            self.set_aside = self.ckpt.with_name(f"last-{st.get('hash') or 'unknown'}.pt")
            self.ckpt.replace(self.set_aside)
            return 0
        self.net.load_state_dict(st["net"])
        self.opt.load_state_dict(st["opt"])
        if self.ema is not None:
            self.ema.load_state_dict(st["ema"])
        self.it, self.elapsed, self.log, self.val_log = st["it"], st["elapsed"], st["log"], \
            st["val"]
        return self.it

    def save(self) -> None:
        """Checkpoint the run atomically (rank 0 only under torchrun)."""
        if not distributed.is_main():
            return
        ema = {} if self.ema is None else {"ema": self.ema.state_dict()}
        torch_files.save(self.ckpt, {"it": self.it, "elapsed": self.elapsed, "log": self.log,
                                     "val": self.val_log, "net": self.net.state_dict(),
                                     "opt": self.opt.state_dict(), **ema,
                                     "hash": config_hash(self.cfg, self.classes)})

    def output_net(self) -> torch.nn.Module:
        """The network model.pt and the validation take: the weights' moving average with
        cfg.ema_decay, else the trained network itself."""
        return self.net if self.ema is None else self.ema.module

    def _draw(self, it: int) -> tuple[RoiDataset, list[int], list[int]]:
        """Iteration it's dataset, and this rank's share of its sample indices and
        augmentation seeds (each sample augmented from its own seed, so a share of the batch
        is augmented as in the whole batch)."""
        rng = np.random.default_rng([self.cfg.seed, it])
        use_real = bool(self.real) and rng.random() < self.cfg.real_ratio
        ds = self.ds_real if use_real else self.ds_syn
        idx = rng.integers(0, len(ds), self.cfg.batch).tolist()
        seeds = rng.integers(0, 2 ** 63 - 1, self.cfg.batch).tolist()
        share = distributed.rank_share(self.cfg.batch)
        return ds, idx[share], seeds[share]

    def load_batch(self, it: int) -> RoiBatch:
        """This rank's part of iteration it's batch (a function of the seed and it alone)."""
        ds, idx, seeds = self._draw(it)
        return ds.batch(idx, [np.random.default_rng(s) for s in seeds])

    def step(self, it: int, batch: RoiBatch | None = None) -> dict[str, float]:
        """One optimiser step on iteration it's batch (loaded here when not given); returns
        the loss terms."""
        batch = (self.load_batch(it) if batch is None else batch).to(self.dev)
        for g in self.opt.param_groups:
            g["lr"] = self.cfg.lr * lr_factor(it - 1, self.cfg)
        self.net.train()
        with devices.autocast(self.dev, self.cfg.cpu_bf16):
            out = self.train_net(batch.roi.contiguous(memory_format=torch.channels_last),
                                 batch.coord2d, batch.cls)
        out = {k: v.float() for k, v in out.items()}
        objs = [self.classes[c] for c in batch.cls.tolist()]
        size = distributed.world()[1]
        # per-pixel terms are normalised by the visible pixels of the whole batch, every rank's
        vis_norm = distributed.all_sum(batch.gt_vis.sum().float()).clamp_min(1.0) / size
        terms = gdrn_losses(out, batch, torch.stack([self.points[o] for o in objs]),
                            [self.syms[o] for o in objs], vis_norm)
        loss = sum(v * (self.cfg.pm_weight if k == "pm" else 1.0) for k, v in terms.items())
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        if self.ema is not None:
            self.ema.update_parameters(self.net)
        vals = distributed.all_sum(torch.stack([loss, *terms.values()]).detach()) / size
        return {"it": it, "loss": float(vals[0]),
                **{k: float(v) for k, v in zip(terms, vals[1:].tolist())}}

    @torch.no_grad()
    def validate(self, max_items: int = 64) -> dict[str, float]:
        """ADD-0.1d recall (Patch-PnP) and mean rotation error on the held-back instances."""
        if not self.val:
            return {}
        net = self.output_net()
        net.eval()
        idx = list(range(min(max_items, len(self.val))))
        hits, errs = [], []
        for i0 in range(0, len(idx), 16):
            batch = self.ds_val.batch(idx[i0:i0 + 16], None)
            with devices.autocast(self.dev, self.cfg.cpu_bf16):
                out = net(batch.roi.to(self.dev), batch.coord2d.to(self.dev),
                          batch.cls.to(self.dev))
            R, t = predicted_pose({k: v.float().cpu() for k, v in out.items()}, batch)
            for b in range(len(R)):
                m = self.models[self.classes[int(batch.cls[b])]]
                Rg, tg = batch.gt_R[b].numpy(), batch.gt_t[b].numpy()
                hits.append(add_recall(R[b].numpy(), t[b].numpy(), Rg, tg, m.points,
                                       m.diameter))
                errs.append(geodesic_deg(R[b].numpy(), Rg))
        return {"it": self.it, "val_add01": float(np.mean(hits)),
                "val_rot_deg": float(np.mean(errs))}

    def train(self, progress: Callable[[dict], None] | None = None) -> None:
        """Run (or resume) to cfg.iterations, the next batches loading while the network
        trains (`batches`)."""
        batches = self.batches(self.it + 1)
        while self.it < self.cfg.iterations:
            t0 = time.perf_counter()
            self._iterate(next(batches), t0, progress)
        batches.close()

    def batches(self, first: int) -> Iterator[RoiBatch]:
        """Iterations first.. cfg.iterations' batches in order: loaded one ahead on a thread
        (image decoding and torch release the GIL), or, with cfg.loader_workers, in that many
        processes (-1: the cores less one) by a torch DataLoader."""
        n = self.cfg.loader_workers
        n = max(1, (os.cpu_count() or 2) - 1) if n < 0 else n
        last = self.cfg.iterations
        if n == 0:
            with ThreadPoolExecutor(1, thread_name_prefix="sgpose-loader") as pool:
                nxt = pool.submit(self.load_batch, first)
                for it in range(first, last + 1):
                    batch = nxt.result()
                    if it + 1 <= last:
                        nxt = pool.submit(self.load_batch, it + 1)
                    yield batch
            return
        init = functools.partial(_loader_init, nice=19 if self.dev.type == "cpu" else 0)
        loader = torch.utils.data.DataLoader(_Iterations(self, first, last), batch_size=None,
                                             num_workers=n, pin_memory=self.dev.type == "cuda",
                                             prefetch_factor=4, worker_init_fn=init)
        yield from loader

    def _iterate(self, batch: RoiBatch, t0: float, progress: Callable[[dict], None] | None
                 ) -> None:
        """Train on the next iteration's batch (timed from t0), then log, validate and
        checkpoint."""
        cfg = self.cfg
        it = self.it + 1
        rec = self.step(it, batch)
        self.elapsed += time.perf_counter() - t0
        self.it = it
        rec["time_s"] = self.elapsed
        self.log.append(rec)
        main = distributed.is_main()
        if main and (it % cfg.val_every == 0 or it == cfg.iterations):
            self.val_log.append(self.validate())
        if progress and main:
            progress(rec)
        if it % cfg.checkpoint_every == 0 or it == cfg.iterations:
            self.save()


def _loader_init(worker: int, nice: int = 0) -> None:
    """A loader process: one thread, at priority nice (19 beside CPU training), quiet about
    batch transfers that the main process broke off."""
    if nice:
        os.nice(nice)
    torch.set_num_threads(1)
    sys.excepthook = quiet_torn_transfers(sys.excepthook)


def quiet_torn_transfers(hook: Callable) -> Callable:
    """sys.excepthook that drops the connection errors of multiprocessing's resource-sharer
    thread and passes every other exception to hook. A loader process hands each batch's
    tensors to the main process over that thread (torch's file_descriptor sharing). When the
    main process is interrupted in mid-handshake (SIGINT), the thread's accept fails with
    BrokenPipe or ConnectionReset, and `_serve` prints it through sys.excepthook: a traceback
    after "sgpose: interrupted". A failed transfer to a live main process raises there too,
    so the main process still reports it."""
    def excepthook(exc_type: type, exc: BaseException, tb: TracebackType | None) -> None:
        code = tb.tb_frame.f_code if tb is not None else None
        if (issubclass(exc_type, (OSError, EOFError)) and code is not None
                and code.co_name == "_serve"
                and Path(code.co_filename).name == "resource_sharer.py"):
            return
        hook(exc_type, exc, tb)
    return excepthook


class _Iterations(torch.utils.data.Dataset):
    """Iterations first..last of a training run as a map-style dataset of whole batches (what
    the DataLoader's worker processes load)."""

    def __init__(self, training: PoseTraining, first: int, last: int):
        self.training, self.first, self.n = training, first, max(0, last - first + 1)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> RoiBatch:
        return self.training.load_batch(self.first + i)
