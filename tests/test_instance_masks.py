"""The numba mask pass of data generation against plain numpy on random maps (ties and empty
instances included), and the writer thread that overlaps encoding with rendering."""

import numpy as np

from sgpose_cli.bop.gt_info import gt_info_entry, gt_info_from_counts
from sgpose_cli.generate.instance_masks import instance_masks
from sgpose_cli.bop import xyz_crop
from sgpose_cli.geometry.camera import bbox_from_mask, xyxy_to_xywh


def _box(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())] if len(xs) else [-1] * 4


def test_instance_masks_match_numpy():
    rng = np.random.default_rng(3)
    H, W, C, n = 37, 53, 5, 4                     # channel 4: distractors, not annotated
    alpha = rng.uniform(0, 1, (H, W)).astype(np.float32)
    share = rng.integers(0, 4, (H, W, C)).astype(np.float32) / 4   # many exact ties
    share[..., 3] = 0                                               # instance 3: never owns
    inst_alpha = rng.uniform(0, 0.9, (H, W, C)).astype(np.float32)
    inst_alpha[..., 2] = 0                                          # 2: only what it owns
    depth = np.where(rng.uniform(size=(H, W)) < 0.9, rng.uniform(0.3, 1, (H, W)), 0)
    depth = depth.astype(np.float32)
    m = instance_masks(alpha, share, inst_alpha, depth, 0.5, n)
    fg = alpha > 0.5
    owner = np.where(fg, np.argmax(share, -1), -1)
    assert np.array_equal(m["owner"], owner)
    for i in range(n):
        vis = owner == i
        full = (inst_alpha[..., i] > 0.5) | vis
        assert np.array_equal(m["full"][i], full)
        s = m["stats"][i]
        assert s["n_visib"] == vis.sum() and s["n_full"] == full.sum()
        assert s["n_valid"] == (full & fg & (depth > 0)).sum()
        assert s["box_visib"] == _box(vis) and s["box_full"] == _box(full)
        assert np.array_equal(m["visib"][i], vis)
        e = gt_info_entry(int(full.sum()), bbox_from_mask(full), full, vis,
                          valid=np.where(fg, depth, 0) > 0)
        assert gt_info_from_counts(s["n_full"], bbox_from_mask(full), s["n_visib"],
                                   s["n_valid"], xyxy_to_xywh(s["box_visib"])) == e
    assert m["stats"][3]["n_visib"] == 0 and m["stats"][3]["box_visib"] == [-1] * 4
    # the writer's crop from a known box equals the one it finds from the mask
    xyz = rng.normal(size=(H, W, 3)).astype(np.float32)
    a = xyz_crop.encode(xyz, m["full"][0], m["stats"][0]["box_full"])
    b = xyz_crop.encode(xyz, m["full"][0])
    assert a["xyxy"] == b["xyxy"] and np.array_equal(a["xyz_crop"], b["xyz_crop"])


def test_overlapped_writer_keeps_order_bounds_the_queue_and_reraises():
    import threading
    import time

    import pytest

    from sgpose_cli.generate.writer import overlapped
    done, ahead = [], []
    lock = threading.Lock()

    def work(i):
        time.sleep(0.01)
        with lock:
            done.append(i)

    with overlapped() as submit:
        for i in range(6):
            submit(work, i)
            ahead.append(i - len(done))       # calls submitted but not finished
    assert done == list(range(6)) and max(ahead) <= 2

    def fail(i):
        if i == 2:
            raise OSError("disk full")
        done.append(i)
    done.clear()
    with pytest.raises(OSError, match="disk full"):
        with overlapped() as submit:
            for i in range(5):
                submit(fail, i)
    assert done == [0, 1]                     # nothing after the failing call ran
