"""BOP files of one chunk (`<split>/{chunk:06d}/`): rgb, depth, mask, mask_visib, scene_gt,
scene_camera (with the world-to-camera pose), scene_gt_info; and the GDRNPP correspondence
crops (`bop.xyz_crop`)."""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sgpose_cli.bop import io, xyz_crop
from sgpose_cli.generate.compose import Frame
from sgpose_cli.generate.layout import SceneSpec


@dataclass
class ChunkFiles:
    """Where one chunk's files go and how they are encoded, and its JSON tables (gt, camera,
    info by image id) as they fill."""

    scene_dir: Path
    """The chunk's scene folder (rgb/, depth/, mask/, mask_visib/, the JSON files)."""
    xyz_dir: Path
    """Its XYZ-crop folder."""
    image_format: str = "jpg"
    jpg_quality: int = 95
    depth_scale: float = 0.1
    """mm per depth-PNG unit."""
    tables: dict = field(default_factory=lambda: {"gt": {}, "camera": {}, "info": {}})


def write_frame(files: ChunkFiles, im_id: int, frame: Frame, spec: SceneSpec) -> None:
    """Write one image's files and add its entries to `files.tables` (gt, camera, info)."""
    sd = files.scene_dir
    io.write_image(sd / io.rgb_name(im_id, files.image_format), frame.rgb, files.jpg_quality)
    d = np.clip(np.round(frame.depth * 1000.0 / files.depth_scale), 0, 65535).astype(np.uint16)
    io.write_image(io.depth_file(sd, im_id), d)
    gts, infos = [], []
    for gt_id, ins in enumerate(frame.instances):
        io.write_mask(io.mask_file(sd, im_id, gt_id), ins.mask)
        io.write_mask(io.mask_file(sd, im_id, gt_id, visib=True), ins.mask_visib)
        xyz_crop.write(io.xyz_crop_file(files.xyz_dir, im_id, gt_id), ins.xyz, ins.mask, ins.box)
        gts.append({"obj_id": ins.obj_id, "cam_R_m2c": ins.R, "cam_t_m2c": ins.t * 1000.0})
        infos.append(ins.info)
    files.tables["gt"][im_id] = gts
    cam = {"cam_K": np.asarray(spec.K, float), "depth_scale": files.depth_scale}
    if spec.R_w2c is not None:     # the world is the table (tabletop) or the object (sphere)
        cam.update({"cam_R_w2c": spec.R_w2c, "cam_t_w2c": np.asarray(spec.t_w2c) * 1000.0})
    files.tables["camera"][im_id] = cam
    files.tables["info"][im_id] = infos


def write_tables(files: ChunkFiles) -> None:
    """The chunk's three JSON files (bop_toolkit formatting)."""
    io.save_scene_gt(files.scene_dir / "scene_gt.json", files.tables["gt"])
    io.save_scene_camera(files.scene_dir / "scene_camera.json", files.tables["camera"])
    io.save_scene_gt_info(files.scene_dir / "scene_gt_info.json", files.tables["info"])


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
