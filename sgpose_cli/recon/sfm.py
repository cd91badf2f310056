"""`--init sfm`: points triangulated by COLMAP from the same views with their known poses
(pycolmap `triangulate_points` on a reconstruction with fixed poses, COLMAP FAQ "Reconstruct
sparse/dense model from known camera poses"), for the paper's comparison only."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from sgpose_cli.errors import SgposeError

MIN_POINTS = 100


def sfm_points(doc: dict, root: Path) -> np.ndarray:
    """3D points (object frame, metres) from SIFT matches of the masked views + triangulation."""
    try:
        import pycolmap
    except ImportError:
        raise SgposeError("--init sfm needs pycolmap: pip install 'sgpose[sfm]'") from None
    from sgpose_cli.bop import io

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "images").mkdir()
        (tmp / "masks").mkdir()
        names, poses = [], {}
        for r in doc["selected"]:
            name = f"{r['im_id']:06d}.png"
            io.write_image(tmp / "images" / name, io.read_image(root / r["rgb"]))
            io.write_mask(tmp / "masks" / f"{name}.png", io.read_mask(root / r["mask_visib"]))
            names.append(name)
            poses[name] = (np.asarray(r["cam_R_m2c"], float).reshape(3, 3),
                           np.asarray(r["cam_t_m2c"], float).reshape(3) / 1000.0)
        K = np.asarray(doc["selected"][0]["cam_K"], float).reshape(3, 3)
        db = tmp / "database.db"
        ro = pycolmap.ImageReaderOptions()
        ro.camera_model = "PINHOLE"
        ro.camera_params = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
        ro.mask_path = str(tmp / "masks")
        eo = pycolmap.FeatureExtractionOptions()
        eo.use_gpu = False
        pycolmap.extract_features(db, tmp / "images", image_names=names,
                                  camera_mode=pycolmap.CameraMode.SINGLE, reader_options=ro,
                                  extraction_options=eo, device=pycolmap.Device.cpu)
        pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
        rec = pycolmap.Reconstruction()
        with pycolmap.Database.open(db) as d:
            for cam in d.read_all_cameras():
                rec.add_camera_with_trivial_rig(cam)
            for im in d.read_all_images():
                R, t = poses[im.name]
                rec.add_image_with_trivial_frame(
                    pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=im.image_id),
                    pycolmap.Rigid3d(matrix=np.hstack([R, t.reshape(3, 1)])))
        out = tmp / "sparse"
        out.mkdir()
        rec = pycolmap.triangulate_points(rec, db, tmp / "images", out, clear_points=True,
                                          refine_intrinsics=False)
        pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    if len(pts) < MIN_POINTS:
        raise SgposeError(f"--init sfm: COLMAP triangulated only {len(pts)} points from "
                          f"{len(names)} views (need {MIN_POINTS}); use the cuboid init")
    return pts
