"""Reconstruction scores against analytic answers: the seen surface of a cube seen head-on."""

from __future__ import annotations

import numpy as np

from sgpose_cli.bop.io import Model
from sgpose_cli.meshrender.render import render_meshes
from sgpose_cli.metrics.recon_metrics import point_cloud_scores, seen_samples


def _cube(h: float = 50.0) -> Model:
    """Axis-aligned cube [-h, h]^3 (mm), 12 outward-wound triangles."""
    v = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return Model(pts=v, faces=np.array(f, np.int64))


def _camera(mask_left_half: bool = False):
    """A camera 500 mm in front of the z = -50 face, looking along +z; GT depth rendered."""
    K = np.array([[800.0, 0, 159.5], [0, 800.0, 159.5], [0, 0, 1]])
    R, t = np.eye(3), np.array([0.0, 0.0, 500.0])
    depth = render_meshes([_cube()], [(R, t)], K, 320, 320, maps=("depth",))["depth"]
    mask = depth > 0
    if mask_left_half:
        mask[:, :160] = False
    return K, R, t, mask, depth


def _face(axis: int, value: float, n: int, rng, h: float = 45.0) -> np.ndarray:
    """n points on the plane x[axis] = value, inside the square |other coordinates| < h."""
    p = rng.uniform(-h, h, (n, 3))
    p[:, axis] = value
    return p


def test_seen_samples_of_a_cube_seen_head_on():
    """The front face is seen, the back face is hidden behind it, a side face is seen only
    within the depth tolerance of the front edge, and the mask limits what is seen."""
    rng = np.random.default_rng(0)
    front, back = _face(2, -50.0, 2000, rng), _face(2, 50.0, 2000, rng)
    side = _face(0, 50.0, 4000, rng, h=49.9)
    cam = _camera()
    assert seen_samples(front, [cam]).all()
    assert not seen_samples(back, [cam]).any()
    s = seen_samples(side, [cam])
    # a side point at z projects inside the front face's image, where the depth is 450 mm: it is
    # seen only while z < -50 + 2 mm (tolerance), 2 % of the side's 100 mm depth (+ rounding)
    assert 0.0 < s.mean() < 0.04
    assert (side[s, 2] < -50.0 + 2.5).all()
    half = seen_samples(front, [_camera(mask_left_half=True)])
    u = 800.0 * front[:, 0] / 450.0 + 159.5
    assert half[u > 161].all() and not half[u < 158].any()
    # a second camera behind the cube sees the back face
    R2, t2 = np.diag([-1.0, 1.0, -1.0]), np.array([0.0, 0.0, 500.0])
    K = cam[0]
    d2 = render_meshes([_cube()], [(R2, t2)], K, 320, 320, maps=("depth",))["depth"]
    assert seen_samples(back, [cam, (K, R2, t2, d2 > 0, d2)]).all()


def test_point_cloud_scores_split_by_seen_surface():
    """Points 0.5 mm off the seen front face and 4 mm off the hidden back face: accuracy on the
    seen part is 1 at 1 mm, on the unseen part 0 at 1 mm and 1 at 5 mm."""
    rng = np.random.default_rng(1)
    cube = _cube()
    front = _face(2, -50.5, 300, rng)          # 0.5 mm in front of the front face
    back = _face(2, 54.0, 100, rng)            # 4 mm behind the back face
    sc = point_cloud_scores(np.concatenate([front, back]), cube.pts, cube.faces,
                            cams=[_camera()])
    assert sc["seen_points"] == 300 / 400
    assert sc["acc_seen@1mm"] == 1.0 and sc["acc_unseen@1mm"] == 0.0
    assert sc["acc_unseen@5mm"] == 1.0 and sc["acc@1mm"] == 0.75
    # the front face, 1/6 of the area, is the seen surface (plus a 2 mm band of each side face)
    assert abs(sc["seen_surface"] - (1 / 6 + 4 * 2 / 600)) < 0.01
    assert "seen_points" not in point_cloud_scores(front, cube.pts, cube.faces)


def test_nearest_pixels_rounds_to_pixel_centres_and_drops_the_rest():
    """Points at known pixels (integer centres) come back exactly; behind the camera or off
    the image they are not ok and get -1; z is the camera depth."""
    from sgpose_cli.geometry.camera import nearest_pixels
    K = np.array([[100.0, 0, 9.5], [0, 50.0, 4.5], [0, 0, 1]])
    R, t = np.eye(3), np.array([0.0, 0.0, 2.0])
    # pixel (u, v) at depth z: x = (u - cx) z / fx, y = (v - cy) z / fy, model z = z - 2
    uv = np.array([[0, 0], [19, 9], [7, 3], [7.4, 3.6]])
    z = np.array([1.0, 3.0, 2.5, 2.5])
    pts = np.stack([(uv[:, 0] - 9.5) * z / 100.0, (uv[:, 1] - 4.5) * z / 50.0, z - 2.0], 1)
    pts = np.concatenate([pts, [[0.0, 0.0, -3.0], [0.2, 0.0, 0.0]]])  # behind; u = 19.5 -> 20
    ok, u, v, zc = nearest_pixels(pts, K, R, t, 20, 10)
    assert ok.tolist() == [True] * 4 + [False, False]
    assert u.tolist() == [0, 19, 7, 7, -1, -1] and v.tolist() == [0, 9, 3, 4, -1, -1]
    assert np.allclose(zc[:4], z)


def test_scores_of_several_clouds_equal_their_scores_one_by_one():
    """One shared GT sample (and seen test) gives each cloud exactly its own scores."""
    from sgpose_cli.metrics.recon_metrics import point_clouds_scores
    rng = np.random.default_rng(2)
    cube = _cube()
    a = _face(2, -50.5, 200, rng)
    b = np.concatenate([_face(2, 54.0, 50, rng), _face(0, 51.0, 80, rng)])
    many = point_clouds_scores({"a": a, "b": b, "none": np.zeros((0, 3))}, cube.pts, cube.faces,
                               cams=[_camera()])
    for name, pts in (("a", a), ("b", b), ("none", np.zeros((0, 3)))):
        one = point_cloud_scores(pts, cube.pts, cube.faces, cams=[_camera()])
        assert many[name].keys() == one.keys()
        for k, v in one.items():   # exactly equal; nan (no point on that part) on both sides
            assert many[name][k] == v or (np.isnan(v) and np.isnan(many[name][k])), k
    assert np.isnan(many["a"]["acc_unseen@1mm"])
    assert many["a"]["acc@1mm"] == 1.0 and many["b"]["acc@1mm"] == 0.0
