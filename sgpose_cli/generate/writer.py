"""BOP files of one chunk (`<split>/{chunk:06d}/`): rgb, depth, mask, mask_visib, scene_gt,
scene_camera (with the world-to-camera pose), scene_gt_info; and the GDRNPP correspondence
crops `{im:06d}_{gt:06d}-xyz.pkl` = {"xyz_crop": float16 (y1:y2+1, x1:x2+1, 3), model frame,
metres; "xyxy": [x1, y1, x2, y2] inclusive, the full mask's box} (GDRNPP
`tools/*/..._gen_xyz.py`; an instance with an empty mask gets a zero crop of the whole image)."""

from __future__ import annotations

import contextlib
import pickle
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.generate.compose import Frame
from sgpose_cli.steps.atomic import atomic_write_bytes


def xyz_crop(xyz: np.ndarray, mask: np.ndarray, box: list[int] | None = None) -> dict:
    """The GDRNPP pickle content of one instance; box: the mask's inclusive [x0, y0, x1, y1]
    when known (found from the mask otherwise)."""
    h, w = mask.shape
    if box is None:
        rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        box = [-1] * 4 if len(rows) == 0 else [cols[0], rows[0], cols[-1], rows[-1]]
    if box[0] < 0:
        return {"xyz_crop": np.zeros((h, w, 3), np.float16), "xyxy": [0, 0, w - 1, h - 1]}
    x1, y1, x2, y2 = (int(v) for v in box)
    return {"xyz_crop": xyz[y1:y2 + 1, x1:x2 + 1].astype(np.float16), "xyxy": [x1, y1, x2, y2]}


def write_frame(chunk: Path, xyz_dir: Path, im_id: int, frame: Frame, K: np.ndarray,
                R_w2c: np.ndarray | None, t_w2c: np.ndarray | None, image_format: str,
                jpg_quality: int, depth_scale: float, tables: dict) -> None:
    """Write one image's files and add its entries to `tables` (gt, camera, info)."""
    io.write_image(chunk / "rgb" / f"{im_id:06d}.{image_format}", frame.rgb, jpg_quality)
    d = np.clip(np.round(frame.depth * 1000.0 / depth_scale), 0, 65535).astype(np.uint16)
    io.write_image(chunk / "depth" / f"{im_id:06d}.png", d)
    gts, infos = [], []
    for gt_id, ins in enumerate(frame.instances):
        io.write_mask(chunk / "mask" / f"{im_id:06d}_{gt_id:06d}.png", ins.mask)
        io.write_mask(chunk / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png", ins.mask_visib)
        atomic_write_bytes(xyz_dir / f"{im_id:06d}_{gt_id:06d}-xyz.pkl",
                           pickle.dumps(xyz_crop(ins.xyz, ins.mask, ins.box), protocol=4))
        gts.append({"obj_id": ins.obj_id, "cam_R_m2c": ins.R, "cam_t_m2c": ins.t * 1000.0})
        infos.append(ins.info)
    tables["gt"][im_id] = gts
    cam = {"cam_K": K, "depth_scale": depth_scale}
    if R_w2c is not None:          # the world is the table (tabletop) or the object (sphere)
        cam.update({"cam_R_w2c": R_w2c, "cam_t_w2c": np.asarray(t_w2c) * 1000.0})
    tables["camera"][im_id] = cam
    tables["info"][im_id] = infos


def write_tables(chunk: Path, tables: dict) -> None:
    """The chunk's three JSON files (bop_toolkit formatting)."""
    io.save_scene_gt(chunk / "scene_gt.json", tables["gt"])
    io.save_scene_camera(chunk / "scene_camera.json", tables["camera"])
    io.save_scene_gt_info(chunk / "scene_gt_info.json", tables["info"])


@contextlib.contextmanager
def overlapped(depth: int = 1) -> Iterator[Callable]:
    """A `submit(fn, *args)` that runs calls in order on one worker thread, at most `depth`
    behind the caller, so that encoding and writing image i (cv2 and file I/O release the GIL)
    overlap rendering image i+1. Waits for every call on exit and re-raises the first error;
    on an error or interrupt in the caller, calls not yet started are dropped and the running
    one finishes before the caller's temporary folders are removed."""
    pool = ThreadPoolExecutor(1, thread_name_prefix="sgpose-writer")
    pending: deque = deque()

    def submit(fn: Callable, *args) -> None:
        while len(pending) >= depth:
            pending.popleft().result()
        pending.append(pool.submit(fn, *args))
    try:
        yield submit
        while pending:
            pending.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
