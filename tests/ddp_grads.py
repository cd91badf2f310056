"""Run under torchrun (or alone): one training step of the tiny preset on DATASET, then rank 0
saves every parameter's gradient to OUT (tests/test_scale.py compares 1 and 2 ranks)."""

from __future__ import annotations

import sys
from dataclasses import replace

import torch

from sgpose_cli.pose import distributed
from sgpose_cli.pose.config import pose_preset
from sgpose_cli.pose.train import PoseTraining

if __name__ == "__main__":
    dataset, work, out = sys.argv[1:4]
    torch.set_num_threads(1)
    cfg = replace(pose_preset("tiny"), iterations=1)
    tr = PoseTraining(dataset, f"{work}/r{distributed.world()[0]}", cfg, [1, 2])
    rec = tr.step(1)
    if distributed.is_main():
        torch.save({"loss": rec["loss"], "grads": {n: p.grad.clone() for n, p in
                                                   tr.net.named_parameters()}}, out)
    distributed.finish()
