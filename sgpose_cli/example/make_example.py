"""Write the example BOP dataset: `test/000001/` with RGB, depth, GT poses, masks and gt_info.

Objects 1 (mug) and 2 (block) are annotated; a distractor box occludes some views without being
annotated (as unmodelled clutter does in LM-O). Backgrounds are random smooth colour fields with
rectangles and noise. Everything follows from the seed, so two runs write identical files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.example.shapes import EXAMPLE_OBJECTS, distractor
from sgpose_cli.geometry.rotations import random_rotation
from sgpose_cli.meshrender.gt_info import instance_gt
from sgpose_cli.meshrender.render import render_meshes

# LINEMOD / LM-O intrinsics (../shared/data/lmo/camera.json).
LM_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
WIDTH, HEIGHT = 640, 480
SCENE_ID = 1


@dataclass
class ExampleConfig:
    """Parameters of `sgpose make-example`."""

    n_images: int = 60
    """Images in the test scene."""
    seed: int = 0
    """Seed of poses, backgrounds and noise."""
    p_close_pair: float = 0.4
    """Share of images where the two objects overlap."""
    p_distractor: float = 0.3
    """Share of images with the unannotated occluder in front."""
    noise_sigma: float = 2.0
    """Sensor noise, 8-bit levels."""

    def problems(self) -> list[tuple[str, str]]:
        """(key, message) for values the generator cannot use."""
        out = []
        if self.n_images < 1:
            out.append(("n_images", f"must be at least 1, got {self.n_images}"))
        for k in ("p_close_pair", "p_distractor"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                out.append((k, f"must be a share in [0, 1], got {getattr(self, k)}"))
        if self.noise_sigma < 0:
            out.append(("noise_sigma", f"must be >= 0, got {self.noise_sigma}"))
        return out


def _background(rng: np.random.Generator) -> np.ndarray:
    """A random textured 640x480 background (smooth field + rectangles + noise), uint8 RGB."""
    import cv2

    low = rng.uniform(30, 220, size=(6, 8, 3)).astype(np.float32)
    img = cv2.resize(low, (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC)
    for _ in range(int(rng.integers(4, 10))):
        x0, y0 = int(rng.integers(0, WIDTH)), int(rng.integers(0, HEIGHT))
        w, h = int(rng.integers(20, 200)), int(rng.integers(20, 150))
        img[y0:y0 + h, x0:x0 + w] = rng.uniform(20, 235, size=3)
    img += rng.normal(0, 6, size=img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def _translation(u: float, v: float, z: float) -> np.ndarray:
    """Camera-frame translation (mm) that projects the model origin to pixel (u, v) at depth z."""
    return (z * np.linalg.solve(LM_K, np.array([u, v, 1.0]))).reshape(3, 1)


def _sample_scene(rng: np.random.Generator, cfg: ExampleConfig):
    """Poses (R, t mm) of object 1, object 2 and maybe the distractor for one image."""
    poses = {}
    u1, v1 = rng.uniform(160, 480), rng.uniform(130, 350)
    z1 = rng.uniform(480, 720)
    poses[1] = (random_rotation(rng), _translation(u1, v1, z1))
    if rng.random() < cfg.p_close_pair:
        u2, v2 = u1 + rng.uniform(-70, 70), v1 + rng.uniform(-60, 60)
        z2 = z1 + rng.choice([-1, 1]) * rng.uniform(120, 200)
    else:
        u2, v2 = 640 - u1 + rng.uniform(-40, 40), rng.uniform(130, 350)
        z2 = rng.uniform(480, 720)
    poses[2] = (random_rotation(rng), _translation(np.clip(u2, 90, 550), np.clip(v2, 80, 400),
                                                   z2))
    if rng.random() < cfg.p_distractor:
        tgt = poses[1 + int(rng.integers(0, 2))][1].reshape(3)
        uvw = LM_K @ tgt
        ud, vd = uvw[0] / uvw[2] + rng.uniform(-60, 60), uvw[1] / uvw[2] + rng.uniform(-50, 50)
        poses[0] = (random_rotation(rng), _translation(ud, vd, tgt[2] - rng.uniform(150, 250)))
    return poses


def make_example(out: Path, cfg: ExampleConfig) -> dict:
    """Write the dataset into `out` (an empty or new folder); returns counts for the report."""
    rng = np.random.default_rng(cfg.seed)
    ds = io.BopDataset(out, must_exist=False)
    models = {oid: fn() for oid, (_, fn) in EXAMPLE_OBJECTS.items()}
    dis = distractor()
    for oid, m in models.items():
        io.save_ply(ds.model_path(oid), m, binary=False)
    info = {oid: io.models_info_from_points(m.pts) for oid, m in models.items()}
    io.save_json(ds.models_dir() / "models_info.json", info)
    # the evaluation models are the same meshes here; ASCII like models/: GDRNPP's is_binary
    # takes a trimesh binary mesh for UTF-16 text under chardet 7 (tests/gdrnpp_readers.py)
    for oid, m in models.items():
        io.save_ply(ds.root / "models_eval" / f"obj_{oid:06d}.ply", m, binary=False)
    io.save_json(ds.root / "models_eval" / "models_info.json", info)
    io.save_json(ds.root / "camera.json", {"cx": LM_K[0, 2], "cy": LM_K[1, 2], "depth_scale": 1.0,
                                            "fx": LM_K[0, 0], "fy": LM_K[1, 1],
                                            "height": HEIGHT, "width": WIDTH})
    io.save_json(ds.root / "dataset_info.json",
                 {"name": "sgpose-example", "obj_names": {str(k): v[0] for k, v in
                                                          EXAMPLE_OBJECTS.items()},
                  "seed": cfg.seed, "note": "procedural objects; models for evaluation only"})
    scene_gt, scene_cam, scene_info, targets = {}, {}, {}, []
    n_inst = 0
    for im_id in range(cfg.n_images):
        poses = _sample_scene(rng, cfg)
        oids = [1, 2]
        mlist = [models[o] for o in oids] + ([dis] if 0 in poses else [])
        plist = [poses[o] for o in oids] + ([poses[0]] if 0 in poses else [])
        ren = render_meshes(mlist, plist, LM_K, WIDTH, HEIGHT, maps=("inst", "rgb", "depth"))
        img = _background(rng)
        fg = ren["inst"] >= 0
        img[fg] = ren["rgb"][fg]
        img = np.clip(img + rng.normal(0, cfg.noise_sigma, img.shape), 0, 255).astype(np.uint8)
        io.write_image(ds.rgb_path("test", SCENE_ID, im_id), img)
        # 16-bit depth in mm (depth_scale 1.0) of everything in the scene, distractor included
        depth = np.clip(np.round(ren["depth"]), 0, 65535).astype(np.uint16)
        io.write_image(ds.scene_dir("test", SCENE_ID) / "depth" / f"{im_id:06d}.png", depth)
        gts = instance_gt(mlist, plist, LM_K, WIDTH, HEIGHT, n_annotated=len(oids))
        scene_gt[im_id] = [{"obj_id": o, "cam_R_m2c": poses[o][0], "cam_t_m2c": poses[o][1]}
                           for o in oids]
        scene_cam[im_id] = {"cam_K": LM_K, "depth_scale": 1.0}
        scene_info[im_id] = [g["info"] for g in gts]
        for gt_id, (o, g) in enumerate(zip(oids, gts)):
            io.write_mask(ds.mask_path("test", SCENE_ID, im_id, gt_id), g["mask"])
            io.write_mask(ds.mask_path("test", SCENE_ID, im_id, gt_id, visib=True),
                          g["mask_visib"])
            # bop_toolkit enumerate_test_targets.py: visib_fract >= 0.1
            if g["info"]["visib_fract"] >= 0.1:
                targets.append({"im_id": im_id, "inst_count": 1, "obj_id": o,
                                "scene_id": SCENE_ID})
            n_inst += 1
    sd = ds.scene_dir("test", SCENE_ID)
    io.save_scene_gt(sd / "scene_gt.json", scene_gt)
    io.save_scene_camera(sd / "scene_camera.json", scene_cam)
    io.save_scene_gt_info(sd / "scene_gt_info.json", scene_info)
    io.save_json(ds.targets_path(), targets)
    return {"images": cfg.n_images, "instances": n_inst, "targets": len(targets),
            "objects": {str(k): v[0] for k, v in EXAMPLE_OBJECTS.items()}}
