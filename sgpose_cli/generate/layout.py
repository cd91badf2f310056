"""Where objects and cameras go in each synthetic image.

- tabletop: the objects stand on a plane (model +Z up, resting on their lowest opaque centres),
  random yaw, footprint circles from their own surfel clouds kept apart (no interpenetration);
  cameras over the upper hemisphere at the distances and elevations of the given views, looking
  at the group, so nearer objects hide farther ones as in LM-O. With the views' directions
  given, each object is turned so that the camera sees it from near one of its own views.
- sphere: one object per image, viewpoints over the part of the viewing sphere the given views
  cover (their elevation and azimuth ranges, widened by a margin) and any in-plane rotation,
  the object off the image centre (the paper's individual-object renders).
- split: poses and cameras of an existing BOP split (the paper's use of the PBR poses).
Poses are object-to-camera (R, t in metres); cameras OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.generate.distractors import distractor
from sgpose_cli.geometry.camera import camera_directions
from sgpose_cli.geometry.rotations import camera_looking_at, random_rotation
from sgpose_cli.splat.object_gaussian import ObjectGaussian

UP = np.array([0.0, 0.0, 1.0])


@dataclass
class ViewRange:
    """Distances (m), elevations and azimuths (rad, model frame, +Z up) of the given views."""

    dist: tuple[float, float]
    elev: tuple[float, float]
    azim: tuple[float, float]      # a counter-clockwise arc from azim[0] to azim[1]
    dirs: np.ndarray | None = None  # (n,2) elevation, azimuth of each view (rad, model frame)


@dataclass
class SceneSpec:
    """One image to render: the camera and every instance (annotated, then distractors)."""

    K: np.ndarray
    width: int
    height: int
    instances: list[tuple[int, np.ndarray, np.ndarray]]       # (obj_id, R, t m)
    distractors: list[tuple[ObjectGaussian, np.ndarray, np.ndarray]] = field(default_factory=list)
    R_w2c: np.ndarray | None = None       # world-to-camera (m), when the layout has a world
    t_w2c: np.ndarray | None = None


def _arc(az: np.ndarray) -> tuple[float, float]:
    """The shortest counter-clockwise arc holding every azimuth (start, end) in rad."""
    a = np.sort(np.mod(az, 2 * np.pi))
    gaps = np.diff(np.concatenate([a, [a[0] + 2 * np.pi]]))
    i = int(np.argmax(gaps))
    start = a[(i + 1) % len(a)]
    return float(start), float(start + 2 * np.pi - gaps[i])


def view_range(doc: dict) -> ViewRange:
    """The ViewRange of a views file's selected views."""
    d, el, az = camera_directions(
        [(r["cam_R_m2c"], np.asarray(r["cam_t_m2c"], float) / 1000.0)
         for r in doc["selected"]]).T
    return ViewRange((float(d.min()), float(d.max())), (float(el.min()), float(el.max())),
                     _arc(az), np.stack([el, az], 1))


def merged(ranges: list[ViewRange]) -> ViewRange:
    """One range spanning several objects' (distances and elevations; azimuth all around)."""
    return ViewRange((min(r.dist[0] for r in ranges), max(r.dist[1] for r in ranges)),
                     (min(r.elev[0] for r in ranges), max(r.elev[1] for r in ranges)),
                     (0.0, 2 * np.pi))


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def place_on_table(footprints: list[float], rng: np.random.Generator, spread: float,
                   tries: int = 200) -> np.ndarray:
    """(n,2) table positions whose footprint circles do not overlap (m)."""
    while True:
        pos: list[np.ndarray] = []
        for r in footprints:
            for _ in range(tries):
                p = rng.uniform(-spread, spread, 2)
                if all(np.linalg.norm(p - q) >= r + footprints[j] for j, q in enumerate(pos)):
                    pos.append(p)
                    break
            else:
                break
        if len(pos) == len(footprints):
            return np.array(pos)
        spread *= 1.1


def near_view(dirs: np.ndarray, rng: np.random.Generator, jitter: float) -> tuple[float, float]:
    """(elevation, azimuth) rad of one of dirs ((n,2), rad), each moved by N(0, jitter rad)."""
    el, az = dirs[int(rng.integers(len(dirs)))]
    return float(el + rng.normal(0, jitter)), float(az + rng.normal(0, jitter))


def tabletop(objs: list[ObjectGaussian], vr: ViewRange, K: np.ndarray, width: int,
             height: int, rng: np.random.Generator, n_distractors: int = 0,
             elev_min_deg: float = 10.0, n_front: int = 0, front_prob: float = 1.0,
             views: list[np.ndarray] | None = None, jitter: float = 0.0) -> SceneSpec:
    """A tabletop scene of every object in `objs` (and distractors) and a camera over it;
    with probability front_prob, up to n_front more distractors float between a random
    object and the camera (`front_of`; one that finds no free place is left out). With
    `views` (per object of objs, its views' (n,2) elevations and azimuths, rad, model frame),
    the camera's elevation is one of a random object's views' and each object is turned
    about +Z so that the camera's azimuth in its frame is one of its own views', each moved
    by N(0, jitter rad): the renders stay where the object Gaussians were fitted."""
    size = float(np.median([o.diameter for o in objs]))
    ds = [distractor(rng, size * rng.uniform(0.6, 1.2)) for _ in range(n_distractors)]
    fps = [o.footprint for o in objs] + [d.footprint for d in ds]
    spread = 0.8 * np.sqrt(np.sum(np.square(fps)) * 1.5)
    xy = place_on_table(fps, rng, spread)
    world = []
    for o, p in zip(objs + ds, xy):
        world.append((_rz(rng.uniform(0, 2 * np.pi)), np.array([p[0], p[1], o.rest_z])))
    target = np.array([*xy[:len(objs)].mean(0), 0.5 * size]) + rng.normal(0, 0.1 * size, 3)
    dist = rng.uniform(*vr.dist)
    lo, hi = np.radians(elev_min_deg), np.radians(85)
    if views is None:
        lo = max(vr.elev[0], lo)
        elev = rng.uniform(lo, max(lo, min(vr.elev[1], hi)))
    else:
        elev = float(np.clip(near_view(views[int(rng.integers(len(objs)))], rng, jitter)[0],
                             lo, hi))
    az = rng.uniform(0, 2 * np.pi)
    centre = target + dist * np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az),
                                       np.sin(elev)])
    Rc, tc = camera_looking_at(centre, target, UP, rng.normal(0, np.radians(5)))
    for i, dirs in enumerate(views or []):
        # the yaw drawn above is replaced, not skipped, so that the positions, distractors and
        # camera are those of viewpoints "all" for the same seed; in the object's frame the
        # camera's azimuth is the world's less the object's yaw
        d = centre - world[i][1]
        world[i] = (_rz(np.arctan2(d[1], d[0]) - near_view(dirs, rng, jitter)[1]), world[i][1])
    if n_front and front_prob < 1 and rng.random() >= front_prob:
        n_front = 0
    balls = [(tw + Rw @ g.opaque.mean(0), g.diameter / 2) for g, (Rw, tw) in
             zip(objs + ds, world)] if n_front else []
    for _ in range(n_front):        # drawn after the camera: n_front = 0 leaves the stream
        d, Rw = distractor(rng, size * rng.uniform(0.6, 1.2)), random_rotation(rng)
        m, low = Rw @ d.opaque.mean(0), (d.opaque @ Rw.T)[:, 2].min()
        q = front_of(balls[int(rng.integers(len(objs)))], centre, balls, d.diameter / 2,
                     m[2] - low, rng)
        if q is not None:           # q: the centre of its opaque surfels, its base >= 0
            ds.append(d)
            balls.append((q, d.diameter / 2))
            world.append((Rw, q - m))
    poses = [(Rc @ Rw, Rc @ tw + tc) for Rw, tw in world]
    return SceneSpec(K, width, height,
                     [(o.obj_id, *poses[i]) for i, o in enumerate(objs)],
                     [(d, *poses[len(objs) + j]) for j, d in enumerate(ds)], Rc, tc)


def front_of(ball: tuple[np.ndarray, float], cam: np.ndarray,
             balls: list[tuple[np.ndarray, float]], r: float, lift: float,
             rng: np.random.Generator, tries: int = 20) -> np.ndarray | None:
    """A centre (3,) m for an occluder of radius r on the line of sight in front of the
    object ball = (centre, radius) as the camera at cam sees it: towards the camera by 1-1.6
    touching distances, off the line of sight by up to the object's radius, at least lift
    above the table, clear of every (centre, radius) in balls; None when `tries` draws all
    collide. It floats: low shapes on the table in front of an object seldom hide it from
    the views' elevations, while LM-O's test objects are mostly partly hidden by their
    neighbours (58 % below 0.9 visible, against 12 % of the tabletop instances without)."""
    c, r0 = ball
    ahead = (cam - c) / max(float(np.linalg.norm(cam - c)), 1e-9)
    side = np.cross(ahead, UP)
    side = side / max(float(np.linalg.norm(side)), 1e-9)
    up = np.cross(side, ahead)
    for _ in range(tries):
        a, s = rng.uniform(0, 2 * np.pi), r0 * np.sqrt(rng.uniform())   # within r0 sideways
        q = c + ahead * (r0 + r) * rng.uniform(1.0, 1.6) + s * (side * np.cos(a) +
                                                                up * np.sin(a))
        q[2] = max(q[2], lift)
        if all(np.linalg.norm(q - b) >= r + rb for b, rb in balls):
            return q
    return None


def sphere(obj: ObjectGaussian, vr: ViewRange, K: np.ndarray, width: int, height: int,
           rng: np.random.Generator, margin_deg: float = 15.0) -> SceneSpec:
    """One object from a viewpoint inside its views' range, any in-plane rotation."""
    m = np.radians(margin_deg)
    elev = rng.uniform(max(vr.elev[0] - m, -np.pi / 2 + 0.05),
                       min(vr.elev[1] + m, np.pi / 2 - 0.05))
    az = rng.uniform(vr.azim[0] - m, vr.azim[1] + m)
    dist = rng.uniform(*vr.dist)
    target = rng.normal(0, 0.15 * obj.diameter, 3)
    centre = dist * np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
    R, t = camera_looking_at(centre, target, UP, rng.uniform(-np.pi, np.pi))
    return SceneSpec(K, width, height, [(obj.obj_id, R, t)], [], R, t)


def split_scenes(split_dir: Path, obj_ids: set[int]) -> list[SceneSpec]:
    """The images of an existing BOP split with the requested objects at their GT poses (exit 3
    naming the file for a split without scene_camera.json)."""
    split_dir = Path(split_dir)
    if not split_dir.is_dir():
        raise InvalidInputError(split_dir, "the --poses split folder is missing")
    cam_path = split_dir.parent / "camera.json"
    size = io.load_camera(cam_path) if cam_path.is_file() else {"width": 640, "height": 480}
    out = []
    for sd in sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit()):
        if not (sd / "scene_camera.json").is_file():
            raise InvalidInputError(sd / "scene_camera.json", "missing: --poses needs each "
                                                              "scene's cameras")
        gt = io.load_scene_gt(sd / "scene_gt.json")
        cams = io.load_scene_camera(sd / "scene_camera.json")
        for im_id in sorted(gt):
            inst = [(g["obj_id"], np.asarray(g["cam_R_m2c"]).reshape(3, 3),
                     np.asarray(g["cam_t_m2c"], float).reshape(3) / 1000.0) for g in gt[im_id]
                    if g["obj_id"] in obj_ids]
            if inst and im_id in cams:
                out.append(SceneSpec(cams[im_id]["cam_K"], int(size["width"]),
                                     int(size["height"]), inst))
    if not out:
        raise InvalidInputError(split_dir, f"no image shows any of the objects {sorted(obj_ids)}")
    return out
