"""Capsule fitting (mnn_torch.kinematics.capsule_fit): every property is checked by an
independent computation (brute-force distances, a plain principal-axis capsule, a rotation
from rpy written out here, mesh files written here)."""

import math
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mnn_torch.kinematics.capsule_fit import Capsule, capsule_collision_xml, fit_capsule, fit_capsules, main, read_mesh_points


def seg_dist(P, a, b):
    """Brute-force distance of each point to the segment a-b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    s = np.clip((P - a) @ ab / (ab @ ab), 0, 1) if ab @ ab > 0 else np.zeros(len(P))
    return np.sqrt(((P - (a + s[:, None] * ab)) ** 2).sum(axis=1))


def plain_capsule_volume(P):
    """The bounding capsule on the principal axis through the centroid, radius the farthest
    distance from that line, the segment as short as that radius allows."""
    m = P.mean(axis=0)
    u = np.linalg.svd(P - m)[2][0]
    t = (P - m) @ u
    d2 = ((P - m) ** 2).sum(axis=1) - t ** 2
    r = math.sqrt(d2.max())
    h = np.sqrt(np.maximum(r * r - d2, 0))
    L = max(0.0, (t - h).max() - (t + h).min())
    return math.pi * r * r * L + 4 / 3 * math.pi * r ** 3


def capsule_surface(p0, p1, r, n=400):
    """Points on the surface of the capsule p0-p1, radius r (rings on the side, spiral caps)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    L = np.linalg.norm(p1 - p0)
    w = (p1 - p0) / L
    e = np.cross(w, [1.0, 0, 0] if abs(w[0]) < 0.9 else [0, 1.0, 0])
    e /= np.linalg.norm(e)
    f = np.cross(w, e)
    th = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    side = [p0 + z * w + r * (np.cos(a) * e + np.sin(a) * f) for z in np.linspace(0, L, 9) for a in th]
    k = np.arange(n) + 0.5
    polar, az = np.arccos(1 - k / n), np.pi * (1 + 5 ** 0.5) * k  # spiral on the half-sphere
    cap = np.stack([np.cos(polar), np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az)], axis=1)
    top = p1 + r * (cap[:, :1] * w + cap[:, 1:2] * e + cap[:, 2:] * f)
    bottom = p0 + r * (-cap[:, :1] * w + cap[:, 1:2] * e + cap[:, 2:] * f)
    return np.vstack([np.array(side), top, bottom])


def rpy_rotation(roll, pitch, yaw):
    """URDF rpy as Rz(yaw) @ Ry(pitch) @ Rx(roll), the three factors written out."""
    cr, sr, cp, sp, cy, sy = map(float, (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@pytest.fixture(scope="module")
def clouds():
    rng = np.random.default_rng(7)
    blob = rng.normal(size=(300, 3)) * [0.2, 0.05, 0.03]
    blob = blob @ np.linalg.qr(rng.normal(size=(3, 3)))[0].T + [0.1, -0.2, 0.3]
    ell = np.vstack([rng.uniform([0, 0, 0], [0.3, 0.05, 0.05], (150, 3)),
                     rng.uniform([0.25, 0, 0], [0.3, 0.05, 0.2], (150, 3))])
    return {"blob": blob, "ell": ell}


@pytest.fixture(scope="module")
def fits(clouds):
    return {name: fit_capsule(P) for name, P in clouds.items()}


def test_capsule_covers_every_point(clouds, fits):
    for name, P in clouds.items():
        c = fits[name]
        assert isinstance(c, Capsule) and len(c.p0) == 3 and len(c.p1) == 3
        assert seg_dist(P, c.p0, c.p1).max() <= c.radius * (1 + 1e-12), name
        assert c.volume == pytest.approx(math.pi * c.radius ** 2 * c.length + 4 / 3 * math.pi * c.radius ** 3)


def test_volume_not_above_plain_principal_axis_capsule(clouds, fits):
    for name, P in clouds.items():
        plain = plain_capsule_volume(P)
        assert fits[name].volume <= plain * (1 + 1e-9), name
    assert fits["ell"].volume < 0.95 * plain_capsule_volume(clouds["ell"])  # the optimisation does something


def test_recovers_a_known_capsule():
    p0, p1, r = np.array([0.1, -0.05, 0.2]), np.array([-0.1, 0.15, 0.35]), 0.05
    c = fit_capsule(capsule_surface(p0, p1, r))
    assert abs(c.radius - r) < 1e-3
    assert abs(c.length - np.linalg.norm(p1 - p0)) < 1e-3
    ends = np.array([c.p0, c.p1])
    err = min(np.abs(ends - [p0, p1]).max(), np.abs(ends - [p1, p0]).max())
    assert err < 2e-3


def test_two_capsules_cover_the_convex_hull(clouds):
    P = clouds["ell"]
    caps = fit_capsules(P, k=2, grid=8, refine=1)
    assert len(caps) == 2
    rng = np.random.default_rng(3)
    W = rng.dirichlet(np.ones(4), size=2000)  # points inside the hull: convex combinations
    inside = np.einsum("nk,nkd->nd", W, P[rng.integers(0, len(P), size=(2000, 4))])
    for Q in (P, inside):
        excess = np.min([seg_dist(Q, c.p0, c.p1) - c.radius for c in caps], axis=0)
        assert excess.max() <= 1e-12
    assert sum(c.volume for c in caps) < fit_capsule(P).volume
    with pytest.raises(ValueError):
        fit_capsules(P, k=3)


@pytest.mark.parametrize("p0,p1", [((0.1, 0.2, 0.3), (0.4, -0.1, 0.5)), ((0, 0, 0), (0, 0, -0.2)),
                                   ((0, 0, 0), (0, 0, 0.2)), ((0.1, 0, 0), (-0.2, 0, 0))])
def test_collision_xml_places_the_cylinder_on_the_axis(p0, p1):
    c = Capsule(p0, p1, 0.0512345678912)
    xml = capsule_collision_xml(c, "    ")
    assert all(line.startswith("    ") for line in xml.splitlines())
    el = ET.fromstring(xml)
    assert el.tag == "collision"
    xyz = np.array(el.find("origin").get("xyz").split(), float)
    R = rpy_rotation(*map(float, el.find("origin").get("rpy").split()))
    cyl = el.find("geometry/cylinder")
    L, rad = float(cyl.get("length")), float(cyl.get("radius"))
    d = np.subtract(p1, p0)
    assert np.allclose(xyz, np.add(p0, p1) / 2, atol=1e-10)
    assert np.allclose(R @ [0, 0, 1], d / np.linalg.norm(d), atol=1e-9)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert L == pytest.approx(np.linalg.norm(d), rel=1e-9)
    assert c.radius <= rad <= c.radius * (1 + 1e-9)  # rounded up: still covers
    ends = [xyz - R @ [0, 0, L / 2], xyz + R @ [0, 0, L / 2]]
    assert np.allclose(ends, [p0, p1], atol=1e-9)


def test_collision_xml_sphere_for_a_zero_length_segment():
    el = ET.fromstring(capsule_collision_xml(Capsule((1, 2, 3), (1, 2, 3), 0.25), 2))
    assert el.find("geometry/cylinder") is None
    assert float(el.find("geometry/sphere").get("radius")) == 0.25
    assert np.allclose(np.array(el.find("origin").get("xyz").split(), float), [1, 2, 3])


TRIS = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 0, 1.5], [1, 0, 0]],
                 [[0.25, -0.5, 2], [1, 1, 1], [0, 1, 0.125]]], dtype=float)


def test_stl_binary_round_trip(tmp_path):
    f = tmp_path / "m.stl"
    body = b"".join(struct.pack("<3f", 0, 0, 1) + struct.pack("<9f", *t.ravel()) + b"\0\0" for t in TRIS)
    f.write_bytes(b"solid looks like ascii but is binary".ljust(80, b" ") + struct.pack("<I", len(TRIS)) + body)
    P = read_mesh_points(f)
    assert np.array_equal(P, TRIS.reshape(-1, 3).astype(np.float32).astype(float))
    assert np.allclose(read_mesh_points(f, scale=(2, 3, 4)), P * [2, 3, 4])


def test_stl_ascii_round_trip(tmp_path):
    f = tmp_path / "m.STL"
    lines = ["solid test"]
    for t in TRIS:
        lines += ["  facet normal 0 0 1", "    outer loop"] + [f"      vertex {x!r} {y!r} {z!r}" for x, y, z in t.tolist()]
        lines += ["    endloop", "  endfacet"]
    f.write_text("\n".join(lines + ["endsolid test"]) + "\n")
    assert np.array_equal(read_mesh_points(f), TRIS.reshape(-1, 3))


def test_obj_round_trip(tmp_path):
    V = np.unique(TRIS.reshape(-1, 3), axis=0)
    f = tmp_path / "m.obj"
    f.write_text("# obj\no m\n" + "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist()) + "vn 0 0 1\nvt 0 0\nf 1 2 3\n")
    assert np.array_equal(read_mesh_points(f), V)


def test_dae_unit_and_node_matrix(tmp_path):
    V = np.array([[0, 0, 0], [10, 0, 0], [0, 20, 0], [0, 0, 30]], float)  # millimetres
    M = np.array([[0, -1, 0, 5], [1, 0, 0, 6], [0, 0, 1, 7], [0, 0, 0, 1]], float)
    ns = "http://www.collada.org/2005/11/COLLADASchema"
    f = tmp_path / "m.dae"
    f.write_text(f"""<?xml version="1.0"?>
<COLLADA xmlns="{ns}" version="1.4.1"><asset><unit name="millimeter" meter="0.001"/></asset>
<library_geometries><geometry id="g"><mesh>
<source id="g-pos"><float_array id="g-arr" count="12">{' '.join(map(repr, V.ravel().tolist()))}</float_array>
<technique_common><accessor source="#g-arr" count="4" stride="3"/></technique_common></source>
<source id="g-nrm"><float_array id="g-n" count="3">9 9 9</float_array></source>
<vertices id="g-v"><input semantic="POSITION" source="#g-pos"/></vertices></mesh></geometry></library_geometries>
<library_visual_scenes><visual_scene id="s"><node id="n"><matrix>{' '.join(map(repr, M.ravel().tolist()))}</matrix>
<instance_geometry url="#g"/></node></visual_scene></library_visual_scenes></COLLADA>""")
    want = (V @ M[:3, :3].T + M[:3, 3]) * 0.001
    assert np.allclose(read_mesh_points(f), want, atol=1e-15)


@pytest.mark.parametrize("name,data", [("bad.stl", b"\x01\x02garbage" * 3), ("bad.stl", b"solid x\nendsolid x\n"),
                                       ("bad.obj", b"v 1 2\n"), ("bad.dae", b"<COLLADA><oops"), ("bad.ply", b"ply\n")])
def test_unreadable_file_gives_one_line_value_error(tmp_path, name, data):
    f = tmp_path / name
    f.write_bytes(data)
    with pytest.raises(ValueError) as e:
        read_mesh_points(f)
    assert str(f) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ValueError, match="missing.stl"):
        read_mesh_points(tmp_path / "missing.stl")


def test_command_line_prints_capsule_and_xml(tmp_path, capsys):
    P = capsule_surface([0, 0, 0], [0, 0, 0.2], 0.05, n=60)
    f = tmp_path / "c.obj"
    f.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in P.tolist()))
    assert main([f"{f}@1,2,3"]) == 0
    out = capsys.readouterr().out
    el = ET.fromstring(out[out.index("<collision>"):])
    xyz = np.array(el.find("origin").get("xyz").split(), float)
    assert np.allclose(xyz, [1, 2, 3.1], atol=1e-3)
    assert float(el.find("geometry/cylinder").get("radius")) == pytest.approx(0.05, abs=1e-3)
