"""Data-parallel training under `torchrun` (DDP): the rank and world size from torchrun's
environment, one process group, and the sums a batch-normalised loss needs.

Every rank draws the whole iteration's batch indices and per-sample augmentation seeds from
(seed, iteration), then loads only its contiguous share of B / W samples; with the per-pixel
normaliser summed over the ranks, W ranks give the gradients of one rank at batch B
(`PoseTraining.step`). torchrun sets RANK, WORLD_SIZE and LOCAL_RANK; the backend is NCCL on
CUDA and gloo on the CPU.
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist

from sgpose_cli.errors import UsageError


def world() -> tuple[int, int, int]:
    """(rank, world size, local rank) of this process ((0, 1, 0) outside torchrun)."""
    env = os.environ
    return int(env.get("RANK", 0)), int(env.get("WORLD_SIZE", 1)), int(env.get("LOCAL_RANK", 0))


def local_size() -> int:
    """Ranks on this machine (LOCAL_WORLD_SIZE; 1 outside torchrun)."""
    return int(os.environ.get("LOCAL_WORLD_SIZE", world()[1]))


def rank_device(dev: torch.device) -> torch.device:
    """This rank's device: CUDA device LOCAL_RANK when dev is CUDA (one GPU per rank)."""
    if dev.type == "cuda" and world()[1] > 1:
        return torch.device("cuda", world()[2])
    return dev


def init(dev: torch.device, batch: int) -> None:
    """Join torchrun's process group (nothing outside torchrun); batch is the global batch,
    split evenly across the ranks (UsageError otherwise)."""
    rank, size, _ = world()
    if size <= 1:
        return
    if batch % size:
        raise UsageError(f"train-pose under torchrun: batch {batch} does not split over "
                         f"{size} ranks (choose a multiple of {size})")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")


def finish() -> None:
    """Leave the process group together (every rank calls it after its last collective); a
    rank that exits with the group's threads alive aborts the process."""
    if dist.is_available() and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def rank_share(n: int) -> slice:
    """This rank's contiguous share of n samples."""
    rank, size, _ = world()
    per = n // size
    return slice(rank * per, (rank + 1) * per)


def all_sum(x: torch.Tensor) -> torch.Tensor:
    """x summed over every rank (x itself outside torchrun)."""
    if world()[1] <= 1:
        return x
    y = x.detach().clone()
    dist.all_reduce(y)
    return y


def barrier() -> None:
    """Wait for every rank (nothing outside torchrun)."""
    if world()[1] > 1 and dist.is_initialized():
        dist.barrier()


def is_main() -> bool:
    """Whether this process writes files and logs (rank 0)."""
    return world()[0] == 0
