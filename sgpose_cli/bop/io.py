"""Read and write BOP files with bop_toolkit's exact keys, units (mm) and JSON style.

Reference: bop_toolkit `bop_toolkit_lib/inout.py` and `docs/bop_datasets_format.md`.
Rotations are row-major 3x3, translations are mm (3x1).
Every loader validates what it reads and raises `InvalidInputError` naming the file and key.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sgpose_cli.errors import InvalidInputError
from sgpose_cli.steps.atomic import atomic_write_text

# Below this norm (mm) a camera-to-object translation cannot be real: it is in metres.
MIN_PLAUSIBLE_T_MM = 10.0
# LM-O GT rotations deviate from orthonormal by up to 0.0096 (|R R^T - I|, det up to 1.014);
# a reflection, a scaled or a garbled matrix is far past this tolerance.
ROTATION_TOL = 0.05


# --------------------------------------------------------------------------------------------
# JSON
# --------------------------------------------------------------------------------------------
def load_json(path: str | Path, keys_to_int: bool = False) -> Any:
    """Load a JSON file; `keys_to_int` turns the top-level (image or object id) keys into int."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(path, "file is missing")
    try:
        text = path.read_text()
    except OSError as e:
        raise InvalidInputError(path, f"cannot read file ({e.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InvalidInputError(path, f"malformed JSON: {e.msg} (column {e.colno})",
                                line=e.lineno) from None
    if keys_to_int:
        if not isinstance(data, dict):
            raise InvalidInputError(path, "expected a JSON object keyed by ids")
        out = {}
        for k, v in data.items():
            try:
                out[int(k)] = v
            except ValueError:
                raise InvalidInputError(path, "key is not an integer id", key=k) from None
        return out
    return data


def _sort_key(k: Any) -> Any:
    """Order ids numerically when every key is an integer, else as strings."""
    try:
        return (0, int(k), "")
    except (TypeError, ValueError):
        return (1, 0, str(k))


def dumps_bop_json(content: Any) -> str:
    """Serialize like bop_toolkit `inout.save_json`: one entry per line, sorted keys."""
    if isinstance(content, dict):
        items = sorted(content.items(), key=lambda kv: _sort_key(kv[0]))
        lines = [f'  "{k}": {json.dumps(_plain(v), sort_keys=True)}' for k, v in items]
        return "{\n" + ",\n".join(lines) + ("\n" if lines else "") + "}"
    if isinstance(content, list):
        lines = [f"  {json.dumps(_plain(v), sort_keys=True)}" for v in content]
        return "[\n" + ",\n".join(lines) + ("\n" if lines else "") + "]"
    return json.dumps(_plain(content), sort_keys=True)


def save_json(path: str | Path, content: Any) -> None:
    """Write `content` atomically in bop_toolkit's JSON style."""
    atomic_write_text(path, dumps_bop_json(content))


def _plain(v: Any) -> Any:
    """numpy scalars/arrays -> plain Python values for json."""
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.reshape(-1)] if v.ndim else v.item()
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


# --------------------------------------------------------------------------------------------
# Field checks
# --------------------------------------------------------------------------------------------
def parse_floats(path: Path, key: str, value: Any, n: int) -> np.ndarray:
    """A list of `n` finite numbers as float64, else InvalidInputError naming the key."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InvalidInputError(path, f"expected {n} numbers", key=key) from None
    if arr.size != n:
        raise InvalidInputError(path, f"expected {n} numbers, got {arr.size}", key=key)
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(path, "contains a non-finite number", key=key)
    return arr


def is_rotation(R: np.ndarray, tol: float = ROTATION_TOL) -> bool:
    """True if R (3x3) is orthonormal with det +1 within `tol`."""
    R = np.asarray(R, dtype=np.float64)
    return (R.shape == (3, 3) and np.abs(R @ R.T - np.eye(3)).max() < tol
            and abs(np.linalg.det(R) - 1.0) < tol)


def check_rotation(path: Path, key: str, R: np.ndarray) -> np.ndarray:
    """Raise InvalidInputError unless R is a rotation matrix."""
    if not is_rotation(R):
        err = np.abs(R @ R.T - np.eye(3)).max()
        raise InvalidInputError(path, f"is not a rotation (|R R^T - I| = {err:.3g}, "
                                      f"det = {np.linalg.det(R):.4f})", key=key)
    return R


def check_translation_mm(path: Path, key: str, t: np.ndarray) -> np.ndarray:
    """Raise InvalidInputError if t (mm) is so short that it must be in metres."""
    if np.linalg.norm(t) < MIN_PLAUSIBLE_T_MM:
        raise InvalidInputError(
            path, f"translation {np.round(t.reshape(-1), 4).tolist()} looks like metres; "
                  "BOP files are in mm", key=key)
    return t


# --------------------------------------------------------------------------------------------
# Per-file loaders and writers
# --------------------------------------------------------------------------------------------
def load_camera(path: str | Path) -> dict[str, float]:
    """`camera.json`: fx, fy, cx, cy, width, height, depth_scale."""
    path = Path(path)
    cam = load_json(path)
    for key in ("fx", "fy", "cx", "cy", "width", "height"):
        if key not in cam:
            raise InvalidInputError(path, "missing", key=key)
    cam = dict(cam)
    cam.setdefault("depth_scale", 1.0)
    return cam


def load_scene_camera(path: str | Path) -> dict[int, dict[str, Any]]:
    """`scene_camera.json` -> {im_id: {cam_K (3x3), depth_scale, [cam_R_w2c, cam_t_w2c]}}."""
    path = Path(path)
    data = load_json(path, keys_to_int=True)
    out: dict[int, dict[str, Any]] = {}
    for im_id, c in data.items():
        if not isinstance(c, dict):
            raise InvalidInputError(path, "expected an object", key=str(im_id))
        if "cam_K" not in c:
            raise InvalidInputError(path, "missing", key=f"{im_id}.cam_K")
        e: dict[str, Any] = {"cam_K": parse_floats(path, f"{im_id}.cam_K", c["cam_K"], 9).reshape(3, 3),
                             "depth_scale": float(c.get("depth_scale", 1.0))}
        if "cam_R_w2c" in c:
            e["cam_R_w2c"] = check_rotation(
                path, f"{im_id}.cam_R_w2c",
                parse_floats(path, f"{im_id}.cam_R_w2c", c["cam_R_w2c"], 9).reshape(3, 3))
        if "cam_t_w2c" in c:
            e["cam_t_w2c"] = parse_floats(path, f"{im_id}.cam_t_w2c", c["cam_t_w2c"], 3).reshape(3, 1)
        for k in ("view_level", "elev", "mode"):
            if k in c:
                e[k] = c[k]
        out[im_id] = e
    return out


def save_scene_camera(path: str | Path, scene_camera: dict[int, dict[str, Any]]) -> None:
    """Write `scene_camera.json` (cam_K row-major, depth_scale, optional w2c in mm)."""
    out = {}
    for im_id, c in scene_camera.items():
        e = {"cam_K": np.asarray(c["cam_K"], float).reshape(-1).tolist(),
             "depth_scale": float(c.get("depth_scale", 1.0))}
        if "cam_R_w2c" in c:
            e["cam_R_w2c"] = np.asarray(c["cam_R_w2c"], float).reshape(-1).tolist()
            e["cam_t_w2c"] = np.asarray(c["cam_t_w2c"], float).reshape(-1).tolist()
        out[im_id] = e
    save_json(path, out)


def load_scene_gt(path: str | Path, check_mm: bool = True) -> dict[int, list[dict[str, Any]]]:
    """`scene_gt.json` -> {im_id: [{obj_id, cam_R_m2c (3x3), cam_t_m2c (3x1, mm)}]}."""
    path = Path(path)
    data = load_json(path, keys_to_int=True)
    out: dict[int, list[dict[str, Any]]] = {}
    for im_id, insts in data.items():
        if not isinstance(insts, list):
            raise InvalidInputError(path, "expected a list of instances", key=str(im_id))
        lst = []
        for gt_id, g in enumerate(insts):
            k = f"{im_id}[{gt_id}]"
            if not isinstance(g, dict):
                raise InvalidInputError(path, "expected an object", key=k)
            for field in ("cam_R_m2c", "cam_t_m2c", "obj_id"):
                if field not in g:
                    raise InvalidInputError(path, "missing", key=f"{k}.{field}")
            R = parse_floats(path, f"{k}.cam_R_m2c", g["cam_R_m2c"], 9).reshape(3, 3)
            check_rotation(path, f"{k}.cam_R_m2c", R)
            t = parse_floats(path, f"{k}.cam_t_m2c", g["cam_t_m2c"], 3).reshape(3, 1)
            if check_mm:
                check_translation_mm(path, f"{k}.cam_t_m2c", t)
            try:
                obj_id = int(g["obj_id"])
            except (TypeError, ValueError):
                raise InvalidInputError(path, "not an integer", key=f"{k}.obj_id") from None
            lst.append({"obj_id": obj_id, "cam_R_m2c": R, "cam_t_m2c": t})
        out[im_id] = lst
    return out


def save_scene_gt(path: str | Path, scene_gt: dict[int, list[dict[str, Any]]]) -> None:
    """Write `scene_gt.json` (R row-major, t in mm)."""
    out = {im_id: [{"cam_R_m2c": np.asarray(g["cam_R_m2c"], float).reshape(-1).tolist(),
                    "cam_t_m2c": np.asarray(g["cam_t_m2c"], float).reshape(-1).tolist(),
                    "obj_id": int(g["obj_id"])} for g in insts]
           for im_id, insts in scene_gt.items()}
    save_json(path, out)


GT_INFO_KEYS = ("bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib",
                "visib_fract")


def load_scene_gt_info(path: str | Path) -> dict[int, list[dict[str, Any]]]:
    """`scene_gt_info.json` -> {im_id: [{bbox_obj, bbox_visib, px_count_*, visib_fract}]}."""
    path = Path(path)
    data = load_json(path, keys_to_int=True)
    for im_id, insts in data.items():
        if not isinstance(insts, list):
            raise InvalidInputError(path, "expected a list of instances", key=str(im_id))
        for gt_id, g in enumerate(insts):
            if "visib_fract" not in g:
                raise InvalidInputError(path, "missing", key=f"{im_id}[{gt_id}].visib_fract")
    return data


def save_scene_gt_info(path: str | Path, info: dict[int, list[dict[str, Any]]]) -> None:
    """Write `scene_gt_info.json`."""
    save_json(path, info)


def check_gt_info_aligned(gt_path: Path, info_path: Path, scene_gt: dict, scene_gt_info: dict
                          ) -> None:
    """scene_gt and scene_gt_info must hold the same images with lists of equal length."""
    for im_id, insts in scene_gt.items():
        if im_id not in scene_gt_info:
            raise InvalidInputError(info_path, f"image {im_id} of {gt_path.name} is missing",
                                    key=str(im_id))
        if len(scene_gt_info[im_id]) != len(insts):
            raise InvalidInputError(
                info_path, f"{len(scene_gt_info[im_id])} instances, but {gt_path.name} has "
                           f"{len(insts)}", key=str(im_id))


def load_models_info(path: str | Path) -> dict[int, dict[str, Any]]:
    """`models_info.json` -> {obj_id: {diameter (mm), min_*, size_*, symmetries_*}}."""
    path = Path(path)
    data = load_json(path, keys_to_int=True)
    for obj_id, info in data.items():
        if "diameter" not in info:
            raise InvalidInputError(path, "missing", key=f"{obj_id}.diameter")
        for i, s in enumerate(info.get("symmetries_discrete", [])):
            parse_floats(path, f"{obj_id}.symmetries_discrete[{i}]", s, 16)
        for i, s in enumerate(info.get("symmetries_continuous", [])):
            for f in ("axis", "offset"):
                if f not in s:
                    raise InvalidInputError(path, "missing",
                                            key=f"{obj_id}.symmetries_continuous[{i}].{f}")
    return data


def load_targets(path: str | Path) -> list[dict[str, int]]:
    """`test_targets_bop19.json`: a list of {scene_id, im_id, obj_id, inst_count}."""
    path = Path(path)
    data = load_json(path)
    if not isinstance(data, list):
        raise InvalidInputError(path, "expected a list of targets")
    out = []
    for i, t in enumerate(data):
        for f in ("scene_id", "im_id", "obj_id"):
            if f not in t:
                raise InvalidInputError(path, "missing", key=f"[{i}].{f}")
        out.append({"scene_id": int(t["scene_id"]), "im_id": int(t["im_id"]),
                    "obj_id": int(t["obj_id"]), "inst_count": int(t.get("inst_count", 1))})
    return out


# --------------------------------------------------------------------------------------------
# Images and masks
# --------------------------------------------------------------------------------------------
def read_image(path: str | Path) -> np.ndarray:
    """Decode an image file (uint8 HxWx3 RGB, or HxW for grey/masks)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(path, "image file is missing")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InvalidInputError(path, "image file cannot be decoded")
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
    return img


def write_image(path: str | Path, img: np.ndarray, jpg_quality: int = 95) -> None:
    """Encode and write an image atomically (RGB uint8 or a 2D mask)."""
    import cv2

    path = Path(path)
    arr = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ext = path.suffix.lower()
    params = [cv2.IMWRITE_JPEG_QUALITY, jpg_quality] if ext in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(ext, arr, params)
    if not ok:
        raise OSError(f"cannot encode {path}")
    from sgpose_cli.steps.atomic import atomic_write_bytes
    atomic_write_bytes(path, buf.tobytes())


def read_mask(path: str | Path) -> np.ndarray:
    """A BOP mask PNG (0/255) as a boolean HxW array."""
    m = read_image(path)
    if m.ndim == 3:
        m = m[..., 0]
    return m > 127


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    """Write a boolean mask as an 8-bit 0/255 PNG (bop_toolkit `calc_gt_masks.py`)."""
    write_image(path, (np.asarray(mask, bool).astype(np.uint8) * 255))


# --------------------------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------------------------
@dataclass
class Model:
    """A triangle mesh in the model frame (mm); colours are uint8 RGB per vertex or None."""

    pts: np.ndarray          # (V, 3) float64, mm
    faces: np.ndarray        # (F, 3) int64
    colors: np.ndarray | None = None  # (V, 3) uint8
    normals: np.ndarray | None = None  # (V, 3) float64


def load_ply(path: str | Path) -> Model:
    """Read a PLY mesh or point cloud (ASCII or binary, optional vertex colours) through
    trimesh."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(path, "model file is missing")
    try:
        mesh = trimesh.load(str(path), process=False, force="mesh")
    except Exception as e:  # trimesh raises many types for broken files
        raise InvalidInputError(path, f"cannot read PLY model ({e})") from None
    pts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    colors = None
    if pts.size == 0:     # a point cloud (no faces), e.g. an exported reconstruction
        cloud = trimesh.load(str(path), process=False)
        pts = np.asarray(getattr(cloud, "vertices", np.zeros((0, 3))), dtype=np.float64)
        faces = np.zeros((0, 3), np.int64)
        cc = getattr(cloud, "colors", None)
        if cc is not None and len(cc) == len(pts):
            colors = np.asarray(cc)[:, :3].astype(np.uint8)
    if pts.size == 0:
        raise InvalidInputError(path, "model has no vertices")
    vc = getattr(mesh.visual, "vertex_colors", None)
    if getattr(mesh.visual, "kind", None) == "vertex" and vc is not None and len(vc) == len(pts):
        colors = np.asarray(vc)[:, :3].astype(np.uint8)
    # the file's own normals only (trimesh would otherwise compute them from the faces)
    normals = np.asarray(mesh.vertex_normals, dtype=np.float64) if _ply_has_normals(path) \
        else None
    return Model(pts=pts, faces=faces, colors=colors, normals=normals)


def _ply_has_normals(path: Path) -> bool:
    """Whether a PLY's vertex element declares nx, ny, nz (read from its header)."""
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    text = head[:head.find(b"end_header")].decode("ascii", "replace")
    vertex = re.split(r"^element ", text, flags=re.M)
    block = next((b for b in vertex if b.startswith("vertex")), "")
    return all(re.search(rf"^property\s+\w+\s+{k}\s*$", block, re.M) for k in ("nx", "ny", "nz"))


def save_ply(path: str | Path, model: Model, binary: bool = True) -> None:
    """Write a PLY mesh (mm) with vertex colours, atomically."""
    import trimesh

    mesh = trimesh.Trimesh(vertices=model.pts, faces=model.faces, process=False,
                           vertex_colors=None if model.colors is None else
                           np.concatenate([model.colors, np.full((len(model.colors), 1), 255,
                                                                 np.uint8)], 1))
    data = trimesh.exchange.ply.export_ply(mesh, encoding="binary" if binary else "ascii",
                                           vertex_normal=True)
    from sgpose_cli.steps.atomic import atomic_write_bytes
    atomic_write_bytes(path, data)


def models_info_from_points(pts: np.ndarray) -> dict[str, float]:
    """models_info entry from mesh vertices (bop_toolkit `calc_model_info.py`): mm."""
    from scipy.spatial import ConvexHull
    from scipy.spatial.distance import pdist

    mn, mx = pts.min(0), pts.max(0)
    try:
        hull = pts[ConvexHull(pts).vertices]
    except Exception:
        hull = pts
    diameter = float(pdist(hull).max()) if len(hull) > 1 else 0.0
    return {"diameter": diameter, "min_x": float(mn[0]), "min_y": float(mn[1]),
            "min_z": float(mn[2]), "size_x": float(mx[0] - mn[0]),
            "size_y": float(mx[1] - mn[1]), "size_z": float(mx[2] - mn[2])}


# --------------------------------------------------------------------------------------------
# Dataset layout
# --------------------------------------------------------------------------------------------
def rgb_file(scene_dir: Path, im_id: int) -> Path:
    """The image of `im_id` in a scene folder (rgb/ then gray/; .png, .jpg, .tif as CosyPose
    tries them); rgb/{im:06d}.png when none exists, which reading then reports as missing."""
    for sub in ("rgb", "gray"):
        for ext in (".png", ".jpg", ".tif"):
            p = Path(scene_dir) / sub / f"{im_id:06d}{ext}"
            if p.is_file():
                return p
    return Path(scene_dir) / "rgb" / f"{im_id:06d}.png"


def rgb_name(im_id: int, ext: str) -> str:
    """rgb/{im:06d}.{ext}, an image's path in its scene folder."""
    return f"rgb/{im_id:06d}.{ext}"


def mask_file(scene_dir: Path, im_id: int, gt_id: int, visib: bool = False) -> Path:
    """mask/ (or mask_visib/) {im:06d}_{gt:06d}.png of a scene folder."""
    return Path(scene_dir) / ("mask_visib" if visib else "mask") / f"{im_id:06d}_{gt_id:06d}.png"


def depth_file(scene_dir: Path, im_id: int) -> Path:
    """depth/{im:06d}.png of a scene folder."""
    return Path(scene_dir) / "depth" / f"{im_id:06d}.png"


def xyz_crop_file(xyz_dir: Path, im_id: int, gt_id: int) -> Path:
    """{im:06d}_{gt:06d}-xyz.pkl of a scene's XYZ-crop folder (`bop.xyz_crop`)."""
    return Path(xyz_dir) / f"{im_id:06d}_{gt_id:06d}-xyz.pkl"


XYZ_LAYOUTS = ("gdrnpp", "bop")
"""Where a dataset keeps its XYZ crops: gdrnpp, <split>/xyz_crop/ (GDRNPP's default
`xyz_root`; bop_toolkit's `get_present_scene_ids` then trips on the non-numeric folder); bop,
xyz_crop/<split>/ (split folders hold scenes only)."""


def xyz_root(root: Path, split: str, layout: str) -> Path:
    """The XYZ-crop folder of a split under a layout (XYZ_LAYOUTS)."""
    if layout not in XYZ_LAYOUTS:
        raise ValueError(f"xyz layout {layout!r} is not one of {XYZ_LAYOUTS}")
    return Path(root) / split / "xyz_crop" if layout == "gdrnpp" else \
        Path(root) / "xyz_crop" / split


class BopDataset:
    """Path templates of a BOP-scenewise dataset root (bop_toolkit `dataset_params.py`);
    xyz_layout: where its XYZ crops are (XYZ_LAYOUTS; None: gdrnpp where
    <split>/xyz_crop/ exists, else bop)."""

    def __init__(self, root: str | Path, must_exist: bool = True, xyz_layout: str | None = None):
        self.root = Path(root)
        self.xyz_layout = xyz_layout
        if must_exist and not self.root.is_dir():
            raise InvalidInputError(self.root, "dataset folder is missing")

    def split_dir(self, split: str) -> Path:
        return self.root / split

    def scene_dir(self, split: str, scene_id: int) -> Path:
        return self.root / split / f"{scene_id:06d}"

    def scene_ids(self, split: str) -> list[int]:
        """Numeric 6-digit scene folders of a split, sorted."""
        d = self.split_dir(split)
        if not d.is_dir():
            raise InvalidInputError(d, "split folder is missing")
        return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())

    def scene_file(self, split: str, scene_id: int, name: str) -> Path:
        return self.scene_dir(split, scene_id) / name

    def rgb_path(self, split: str, scene_id: int, im_id: int) -> Path:
        """The image of `im_id` (`rgb_file`)."""
        return rgb_file(self.scene_dir(split, scene_id), im_id)

    def mask_path(self, split: str, scene_id: int, im_id: int, gt_id: int,
                  visib: bool = False) -> Path:
        return mask_file(self.scene_dir(split, scene_id), im_id, gt_id, visib)

    def depth_path(self, split: str, scene_id: int, im_id: int) -> Path:
        return depth_file(self.scene_dir(split, scene_id), im_id)

    def xyz_root(self, split: str) -> Path:
        """The split's XYZ-crop folder (GDRNPP's `xyz_root`) under this dataset's layout."""
        layout = self.xyz_layout or \
            ("gdrnpp" if xyz_root(self.root, split, "gdrnpp").is_dir() else "bop")
        return xyz_root(self.root, split, layout)

    def xyz_crop_dir(self, split: str, scene_id: int) -> Path:
        """{xyz_root}/{scene:06d}/ of a split's scene."""
        return self.xyz_root(split) / f"{scene_id:06d}"

    def xyz_crop_path(self, split: str, scene_id: int, im_id: int, gt_id: int) -> Path:
        return xyz_crop_file(self.xyz_crop_dir(split, scene_id), im_id, gt_id)

    def models_dir(self, eval_models: bool = False) -> Path:
        """`models_eval/` when asked for and present, else `models/`."""
        if eval_models and (self.root / "models_eval").is_dir():
            return self.root / "models_eval"
        return self.root / "models"

    def model_path(self, obj_id: int, eval_models: bool = False) -> Path:
        return self.models_dir(eval_models) / f"obj_{obj_id:06d}.ply"

    def targets_path(self, name: str = "test_targets_bop19.json") -> Path:
        return self.root / name


def mirror_dataset(src: str | Path, dst: str | Path) -> Path:
    """A writable mirror of a (read-only) dataset: real folders, files as symlinks."""
    src, dst = Path(src).resolve(), Path(dst)
    for dirpath, dirnames, filenames in os.walk(src):
        rel = Path(dirpath).relative_to(src)
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for f in filenames:
            link = dst / rel / f
            if not link.exists() and not link.is_symlink():
                link.symlink_to(Path(dirpath) / f)
    return dst
