"""Splat PLY round trips in both layouts, 3DGS property order, render-view CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sgpose_cli.splat.ply import FLAT_LOG_SCALE, SplatModel, read_splat_ply, write_splat_ply


def _model(n=50, deg=2, seed=0, units="mm"):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return SplatModel(means=rng.normal(size=(n, 3)) * 30, quats=q / np.linalg.norm(q, axis=1,
                                                                                  keepdims=True),
                      scales=rng.uniform(0.5, 3, (n, 2)), opacities=rng.uniform(0.05, 0.95, n),
                      sh=rng.normal(size=(n, (deg + 1) ** 2, 3)) * 0.3, units=units)


@pytest.mark.parametrize("layout", ["3dgs", "2dgs"])
def test_round_trip(tmp_path, layout):
    m = _model()
    p = tmp_path / f"m_{layout}.ply"
    write_splat_ply(p, m, layout=layout)
    r = read_splat_ply(p)
    assert r.units == "mm" and r.sh_degree == 2
    for a, b in [(m.means, r.means), (m.scales, r.scales), (m.opacities, r.opacities),
                 (m.sh, r.sh)]:
        np.testing.assert_allclose(a, b, rtol=2e-6, atol=1e-6)
    # quaternions: the same rotation (sign may not flip here since we store as given)
    np.testing.assert_allclose(np.abs((m.quats * r.quats).sum(1)), 1, atol=1e-6)


def test_3dgs_header_and_values(tmp_path):
    m = _model(n=3, deg=1)
    p = tmp_path / "m.ply"
    write_splat_ply(p, m, sh_degree=None)    # the compact file: only the trained bands
    raw = p.read_bytes()
    head = raw[:raw.find(b"end_header")].decode().splitlines()
    props = [h.split()[-1] for h in head if h.startswith("property")]
    assert props[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert props[9:18] == [f"f_rest_{i}" for i in range(9)]
    assert props[18:] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2",
                          "rot_3"]
    assert any("units=mm" in h for h in head)
    data = np.frombuffer(raw[raw.find(b"end_header\n") + 11:], "<f4").reshape(3, -1)
    assert np.allclose(data[:, 21], FLAT_LOG_SCALE)                       # finite scale_2
    assert np.allclose(data[:, 18], np.log(m.opacities / (1 - m.opacities)), atol=1e-5)
    assert np.allclose(data[:, 3:6], m.normals(), atol=1e-6)
    # channel-major f_rest: f_rest_{c*K+k} = sh[:, 1+k, c]
    assert np.allclose(data[:, 9 + 1 * 3 + 2], m.sh[:, 1 + 2, 1], atol=1e-6)


def test_render_view_cli(run_cli, tmp_path):
    """render-view writes every named map; depth in the PLY's units; mm poses converted."""
    n = 200
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(n, 3))
    pts = 40 * pts / np.linalg.norm(pts, axis=1, keepdims=True)          # 40 mm sphere
    m = SplatModel(means=pts, quats=np.tile([1.0, 0, 0, 0], (n, 1)),
                   scales=np.full((n, 2), 4.0), opacities=np.full(n, 0.9),
                   sh=np.zeros((n, 1, 3)), units="mm")
    write_splat_ply(tmp_path / "s.ply", m)
    (tmp_path / "cam.json").write_text(json.dumps(
        {"cam_K": [500.0, 0, 64, 0, 500.0, 48, 0, 0, 1], "width": 128, "height": 96}))
    (tmp_path / "pose.json").write_text(json.dumps(
        {"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 600]}))
    res = run_cli("render-view", "--model", tmp_path / "s.ply", "--camera", tmp_path / "cam.json",
                  "--pose", tmp_path / "pose.json", "--out", tmp_path / "v.npz", "--png",
                  tmp_path / "v.png")
    assert res.code == 0, res.err
    z = np.load(tmp_path / "v.npz")
    for k in ("rgb", "alpha", "depth", "depth_alpha", "depth_median", "depth_peak", "normal",
              "distortion"):
        assert k in z and z[k].shape[:2] == (96, 128), k
    assert z["alpha"][48, 64] > 0.9
    assert 555 < z["depth"][48, 64] < 570          # front of the sphere: 600 - 40 mm
    assert (tmp_path / "v.png").is_file()
    bad = run_cli("render-view", "--model", tmp_path / "s.ply", "--camera", tmp_path / "pose.json",
                  "--pose", tmp_path / "pose.json", "--out", tmp_path / "w.npz")
    assert bad.code == 3 and "cam_K" in bad.err and not (tmp_path / "w.npz").exists()


def _props(p):
    raw = p.read_bytes()
    return [h.split()[-1] for h in raw[:raw.find(b"end_header")].decode().splitlines()
            if h.startswith("property")]


def _strip_comment(p):
    """The file as a tool that re-saves it would leave it: no sgpose comment."""
    raw = p.read_bytes()
    head, body = raw.split(b"end_header\n", 1)
    lines = [ln for ln in head.decode().splitlines() if not ln.startswith("comment")]
    p.write_bytes(("\n".join(lines) + "\nend_header\n").encode() + body)


def test_default_file_has_degree_3_bands_and_reads_back_the_trained_degree(tmp_path):
    """3DGS / 2DGS loaders assume 45 f_rest: the default pads with zeros; our reader trims
    them by the comment; without the comment it reads degree 3 with zero higher bands."""
    m = _model(n=20, deg=1)
    write_splat_ply(tmp_path / "m.ply", m)
    props = _props(tmp_path / "m.ply")
    assert len([k for k in props if k.startswith("f_rest_")]) == 45
    r = read_splat_ply(tmp_path / "m.ply")
    assert r.sh_degree == 1 and np.allclose(r.sh, m.sh, atol=1e-6)
    _strip_comment(tmp_path / "m.ply")
    r3 = read_splat_ply(tmp_path / "m.ply")
    assert r3.sh_degree == 3 and np.allclose(r3.sh[:, :4], m.sh, atol=1e-6)
    assert np.all(r3.sh[:, 4:] == 0)


def test_units_without_the_comment_are_inferred_and_said(tmp_path):
    m = _model(n=30, units="mm")              # ~100 units across: mm
    write_splat_ply(tmp_path / "mm.ply", m)
    _strip_comment(tmp_path / "mm.ply")
    r = read_splat_ply(tmp_path / "mm.ply")
    assert r.units == "mm" and r.units_source.startswith("inferred")
    small = SplatModel(m.means / 1000.0, m.quats, m.scales / 1000.0, m.opacities, m.sh, "m")
    write_splat_ply(tmp_path / "m.ply", small)
    _strip_comment(tmp_path / "m.ply")
    assert read_splat_ply(tmp_path / "m.ply").units == "m"
    assert read_splat_ply(tmp_path / "m.ply", units="mm").units_source == "given"


def _foreign_ply(path, props, rows, extra_head=()):
    head = ["ply", "format binary_little_endian 1.0", *extra_head,
            f"element vertex {len(rows)}"] + [f"property {t} {n}" for n, t in props]
    dt = np.dtype([(n, {"float": "<f4", "uchar": "u1", "uint": "<u4"}[t]) for n, t in props])
    arr = np.zeros(len(rows), dt)
    for i, r in enumerate(rows):
        arr[i] = tuple(r)
    path.write_bytes(("\n".join(head + ["end_header"]) + "\n").encode() + arr.tobytes())


def test_uchar_rgb_colours_are_read_as_sh_dc(tmp_path):
    from sgpose_cli.splat.sh import C0
    props = [(n, "float") for n in ("x", "y", "z")] + [(c, "uchar") for c in
                                                        ("red", "green", "blue")] + \
        [(n, "float") for n in ("opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1",
                                "rot_2", "rot_3")]
    _foreign_ply(tmp_path / "rgb.ply", props, [[0, 0, 0, 255, 0, 51, 0.0, -3, -3, -3, 1, 0, 0, 0],
                                               [1, 0, 0, 0, 255, 0, 0.0, -3, -3, -3, 1, 0, 0, 0]])
    r = read_splat_ply(tmp_path / "rgb.ply", units="m")
    rgb = C0 * r.sh[:, 0] + 0.5
    assert np.allclose(rgb, [[1, 0, 0.2], [0, 1, 0]], atol=1e-6) and r.sh_degree == 0


def test_layouts_it_cannot_read_are_refused_with_exit_3(run_cli, tmp_path):
    _foreign_ply(tmp_path / "c.ply", [("min_x", "float")], [[0]],
                 extra_head=["element chunk 1"])
    raw = (tmp_path / "c.ply").read_bytes().replace(b"element vertex 1\n", b"")
    (tmp_path / "c.ply").write_bytes(raw)
    (tmp_path / "cam.json").write_text(json.dumps({"cam_K": [50, 0, 15.5, 0, 50, 15.5, 0, 0, 1],
                                                   "width": 32, "height": 32}))
    (tmp_path / "pose.json").write_text(json.dumps({"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                                                    "cam_t_m2c": [0, 0, 500]}))
    args = ["render-view", "--camera", tmp_path / "cam.json", "--pose", tmp_path / "pose.json",
            "--out", tmp_path / "v.npz"]
    res = run_cli(*args, "--model", tmp_path / "c.ply")
    assert res.code == 3 and "compressed splat PLY" in res.err
    _foreign_ply(tmp_path / "n.ply", [("x", "float"), ("y", "float"), ("z", "float")], [[0, 0, 0]])
    res = run_cli(*args, "--model", tmp_path / "n.ply")
    assert res.code == 3 and "'opacity'" in res.err
    (tmp_path / "a.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    res = run_cli(*args, "--model", tmp_path / "a.ply")
    assert res.code == 3 and "binary little-endian" in res.err
