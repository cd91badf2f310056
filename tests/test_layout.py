"""The tabletop layout's occluders in front of the objects (`generate.layout.front_of`):
where they stand, that they leave the rest of the scene as it was, and that they hide more
of the annotated objects in rendered images."""

from __future__ import annotations

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.generate import layout
from sgpose_cli.splat.object_gaussian import ObjectGaussian

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _box(obj_id: int, half: tuple, seed: int) -> ObjectGaussian:
    """An opaque box of surfels, half extents in m, its base at z = 0 (model +Z up)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (400, 3)) * half + np.array([0, 0, half[2]])
    n = len(p)
    return ObjectGaussian(obj_id, p, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 2), 0.003),
                          np.ones(n), np.zeros((n, 1, 3)))


def _scene(n_front: int, seed: int, front_prob: float = 1.0):
    objs = [_box(1, (0.03, 0.02, 0.04), 0), _box(2, (0.05, 0.03, 0.02), 1)]
    vr = layout.ViewRange((0.6, 0.9), (np.radians(20), np.radians(60)), (0.0, 2 * np.pi))
    return layout.tabletop(objs, vr, K, 640, 480, np.random.default_rng(seed), 1,
                           n_front=n_front, front_prob=front_prob), objs


def test_front_prob_is_the_share_of_scenes_with_front_occluders():
    got = []
    for seed in range(200):
        base, _ = _scene(0, seed)
        spec, _ = _scene(3, seed, front_prob=0.25)
        got.append(len(spec.distractors) > 1)
        assert np.array_equal(spec.t_w2c, base.t_w2c)
        if not got[-1]:          # the others are the scene without them
            assert all(np.array_equal(a[2], b[2]) for a, b in zip(spec.instances,
                                                                 base.instances))
    assert 0.15 < np.mean(got) < 0.35, np.mean(got)


def test_front_occluders_stand_before_an_object_and_leave_the_rest_of_the_scene():
    placed = 0
    for seed in range(20):
        base, objs = _scene(0, seed)
        spec, _ = _scene(3, seed)
        # drawn after the camera: the objects, the first distractor and the camera are as
        # without them, byte for byte
        assert np.array_equal(spec.R_w2c, base.R_w2c) and np.array_equal(spec.t_w2c,
                                                                         base.t_w2c)
        for (o1, R1, t1), (o2, R2, t2) in zip(spec.instances, base.instances):
            assert o1 == o2 and np.array_equal(R1, R2) and np.array_equal(t1, t2)
        assert 1 <= len(spec.distractors) <= 4        # one whose tries all collide is left out
        assert np.array_equal(spec.distractors[0][2], base.distractors[0][2])
        placed += len(spec.distractors) - 1
        # bounding balls in the camera frame: a front occluder's overlaps no other's (those
        # on the table are kept apart by their footprints instead)
        balls = [(R @ g.opaque.mean(0) + t, g.diameter / 2) for g, (_, R, t) in
                 zip(objs, spec.instances)]
        balls += [(R @ d.opaque.mean(0) + t, d.diameter / 2) for d, R, t in spec.distractors]
        for i in range(len(objs) + 1, len(balls)):
            for j in range(i):
                assert np.linalg.norm(balls[i][0] - balls[j][0]) >= \
                    balls[i][1] + balls[j][1] - 1e-9
        # each front occluder is nearer the camera than some object, and their bounding
        # balls' disks overlap in the image
        for c, r in balls[len(objs) + 1:]:
            def hides(b):
                (co, ro) = b
                uv_o, uv = (K @ co)[:2] / co[2], (K @ c)[:2] / c[2]
                return c[2] < co[2] and np.linalg.norm(uv - uv_o) <= K[0, 0] * (ro / co[2] +
                                                                                 r / c[2])
            assert any(hides(b) for b in balls[:len(objs)])
        # above the table: the lowest surfel of each occluder (world +Z up) at z >= 0
        Rw, tw = spec.R_w2c, spec.t_w2c
        for d, R, t in spec.distractors[1:]:
            world = (Rw.T @ (R @ d.opaque.T + t[:, None] - tw[:, None])).T
            assert world[:, 2].min() >= -1e-6
    assert placed >= 25                 # of 60 asked for, beside two small objects


def test_front_occluders_hide_more_of_the_objects(run_cli, recon_ws, tmp_path, monkeypatch):
    import shutil
    share = {}
    for n in (0, 3):
        ws = tmp_path / f"ws{n}"
        shutil.copytree(recon_ws, ws, ignore=shutil.ignore_patterns("train_pbr", "xyz_crop",
                                                                    "bop"))
        monkeypatch.setenv("SGPOSE_RENDER_OCCLUDED_FRONT_OCCLUDERS", str(n))
        res = run_cli("-w", ws, "render-occluded", "--obj", "mug,block", "--n", "8")
        assert res.code == 0, res.err
        info = io.load_scene_gt_info(ws / "train_pbr/000000/scene_gt_info.json")
        v = [e["visib_fract"] for es in info.values() for e in es]
        assert len(v) == 16                     # the annotations are the same two per image
        share[n] = float(np.mean(np.asarray(v) < 0.9))
    assert share[3] > share[0] + 0.1, share


def _angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.angle(np.exp(1j * a))


def test_view_viewpoints_put_the_camera_where_each_objects_views_saw_it():
    objs = [_box(1, (0.03, 0.02, 0.04), 0), _box(2, (0.05, 0.03, 0.02), 1)]
    vr = layout.ViewRange((0.6, 0.9), (np.radians(20), np.radians(60)), (0.0, 2 * np.pi))
    views = [np.radians([[25.0, 30.0], [35.0, 60.0]]),          # (elevation, azimuth)
             np.radians([[40.0, -100.0], [50.0, -80.0], [45.0, -90.0]])]
    all_el = np.concatenate([v[:, 0] for v in views])
    for seed in range(30):
        spec = layout.tabletop(objs, vr, K, 640, 480, np.random.default_rng(seed), 1,
                               views=views, jitter=0.0)
        axis = spec.R_w2c.T @ np.array([0.0, 0, 1])            # optical axis, world frame
        assert np.min(np.abs(np.arcsin(-axis[2]) - all_el)) < 1e-9
        for (o, R, t), v in zip(spec.instances, views):
            c = -R.T @ t                                        # camera centre, model frame
            assert np.min(np.abs(_angle(np.arctan2(c[1], c[0]) - v[:, 1]))) < 1e-9
    # moved by the jitter: within a few of its standard deviations of a view, not beyond
    off = []
    for seed in range(100):
        spec = layout.tabletop(objs, vr, K, 640, 480, np.random.default_rng(seed), 1,
                               views=views, jitter=np.radians(10))
        o, R, t = spec.instances[0]
        c = -R.T @ t
        off.append(np.min(np.abs(_angle(np.arctan2(c[1], c[0]) - views[0][:, 1]))))
    assert 2 < np.degrees(np.median(off)) < 12 and np.degrees(max(off)) < 45


def test_view_range_holds_each_views_direction():
    R = np.eye(3)
    doc = {"selected": [{"cam_R_m2c": R.ravel().tolist(),
                         "cam_t_m2c": (-R @ np.array(c) * 1000).tolist()}
                        for c in ([0.5, 0.0, 0.5], [0.0, -0.7, 0.0])]}
    vr = layout.view_range(doc)
    assert np.allclose(np.degrees(vr.dirs), [[45.0, 0.0], [0.0, -90.0]])
