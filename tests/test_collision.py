"""Collision checking (mnn_torch.collision): the bodies read from a URDF, the scene reader, the
compiled distances against pinocchio's GeometryModel with coal on the same primitives, the
clearance and its pair, the sampled ignore list, and collision-free solving (every answer
marked reachable checked free with coal, the others named).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from mnn_torch.collision import CollisionError, CollisionModel, SceneError, load_scene, scene_from_dict
from mnn_torch.collision.model import sampled_pairs
from mnn_torch.kinematics.rotations import rpy_matrix
from mnn_torch.data.regions import uniform_postures
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.kinematics.urdf import URDFError, panda_urdf_path, parse_collision

pytest.importorskip("numba")
pin = pytest.importorskip("pinocchio")
coal = pytest.importorskip("coal")

SCENE = {"obstacles": [
    {"box": {"size": [1.0, 0.8, 0.05], "xyz": [0.45, 0.0, 0.08], "rpy": [0.1, 0.2, 0.3]}, "name": "table"},
    {"sphere": {"radius": 0.1, "xyz": [0.5, 0.3, 0.4]}},
    {"capsule": {"radius": 0.05, "length": 0.6, "xyz": [0.6, -0.3, 0.3], "rpy": [0.5, 0.0, 0.2]}},
    {"box": {"size": [0.2, 0.3, 0.4], "xyz": [0.3, 0.3, 0.7], "rpy": [0.0, 0.7, -0.4]}},
]}

#: the shipped cell: a table under the arm, a crate and a wall
CELL = str(panda_urdf_path().parent / "panda-cell.yaml")


@pytest.fixture(scope="module")
def panda():
    return SerialChain(str(panda_urdf_path()), "panda_link8", task="pose")


@pytest.fixture(scope="module")
def shapes_urdf(tmp_path_factory):
    """The shipped Panda with more geometry: a box, a sphere, a URDF <capsule> and a mesh (an STL
    written here) on some links, and a moving finger below the hand (not read)."""
    d = tmp_path_factory.mktemp("shapes")
    corners = np.array([[x, y, z] for x in (-0.03, 0.04) for y in (-0.05, 0.02) for z in (-0.08, 0.01)])
    tri = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4),
           (1, 5, 7), (1, 7, 3)]
    lines = ["solid box"] + ["facet normal 0 0 0\n outer loop\n" + "".join(f"  vertex {a} {b} {c}\n" for a, b, c in corners[list(t)])
                             + " endloop\nendfacet" for t in tri] + ["endsolid box"]
    (d / "part.stl").write_text("\n".join(lines))
    text = panda_urdf_path().read_text()
    extra = {
        "panda_link3": '<collision><origin xyz="0.01 0.02 -0.05" rpy="0.2 0 0"/><geometry><mesh filename="part.stl"/></geometry></collision>',
        "panda_link5": '<collision><origin xyz="0 0.08 -0.05"/><geometry><sphere radius="0.06"/></geometry></collision>',
        "panda_link6": '<collision><origin xyz="0.04 0 0" rpy="0.3 0.1 0"/><geometry><box size="0.12 0.08 0.1"/></geometry></collision>',
        "panda_link7": '<collision><origin xyz="0 0.01 0.03" rpy="0 0.4 0"/><geometry><capsule radius="0.03" length="0.05"/></geometry></collision>',
    }
    for link, xml in extra.items():
        text = re.sub(f'(<link name="{link}">)', r"\1" + xml, text, count=1)
    text = text.replace("</robot>", '<link name="finger"><collision><geometry><sphere radius="0.02"/></geometry></collision></link>'
                        '<joint name="finger_joint" type="prismatic"><parent link="panda_hand"/><child link="finger"/>'
                        '<axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/></joint></robot>')
    path = d / "shapes.urdf"
    path.write_text(text)
    return path, corners


def _coal_geometry(model: CollisionModel, from_urdf: bool):
    """pinocchio's model of the URDF and a GeometryModel of coal Capsules / Spheres in the bodies'
    order, and coal objects of the scene's obstacles. ``from_urdf``: the geometry as pinocchio
    reads the URDF's collision elements (each cylinder made the coal Capsule of its radius and
    length, on pinocchio's own placement), so that the frames and origins are checked too; else
    our bodies on their joints' frames (for geometry pinocchio does not read: boxes, meshes)."""
    pm = pin.buildModelFromUrdf(str(model.arm.model.urdf))
    gm = pin.GeometryModel()
    if from_urdf:
        read = pin.buildGeomFromUrdf(pm, str(model.arm.model.urdf), pin.GeometryType.COLLISION)
        by_name = {g.name: g for g in read.geometryObjects}
        seen: dict = {}
        for b in model.bodies:
            k = seen[b.link] = seen.get(b.link, -1) + 1
            g = by_name[f"{b.link}_{k}"]
            geo = coal.Capsule(g.geometry.radius, 2 * g.geometry.halfLength)
            gm.addGeometryObject(pin.GeometryObject(b.name, g.parentJoint, g.parentFrame, g.placement, geo))
    else:
        for b in model.bodies:
            geo = coal.Capsule(b.radius, 2 * b.half) if b.half > 0 else coal.Sphere(b.radius)
            gm.addGeometryObject(pin.GeometryObject(b.name, b.frame + 1, 0, pin.SE3(np.array(b.rot), np.array(b.centre)), geo))
    obstacles = []
    for o in model.scene.obstacles:
        geo = {"box": lambda: coal.Box(*(2 * np.array(o.dims))), "sphere": lambda: coal.Sphere(o.dims[0]),
               "capsule": lambda: coal.Capsule(o.dims[0], 2 * o.dims[1])}[o.shape]()
        obstacles.append((geo, coal.Transform3s(np.array(o.rot), np.array(o.xyz))))
    return pm, gm, obstacles


def _coal_distances(model: CollisionModel, Q: np.ndarray, from_urdf: bool = False) -> np.ndarray:
    """Every pair's distance (B, P) from coal (signed where it overlaps) at the postures Q."""
    pm, gm, obstacles = _coal_geometry(model, from_urdf)
    pd, gd = pm.createData(), pin.GeometryData(gm)
    out = np.empty((len(Q), len(model.pairs)))
    at = [pm.joints[pm.getJointId(name)].idx_q for name in model.arm.joint_names]  # (a finger joint stays at 0)
    for r, q in enumerate(Q):
        qp = pin.neutral(pm)
        qp[at] = q
        pin.forwardKinematics(pm, pd, qp)
        pin.updateGeometryPlacements(pm, pd, gm, gd)
        for k, (i, j, world) in enumerate(model.pairs):
            ta = coal.Transform3s(gd.oMg[i].rotation, gd.oMg[i].translation)
            if world:
                gb, tb = obstacles[j]
            else:
                gb, tb = gm.geometryObjects[j].geometry, coal.Transform3s(gd.oMg[j].rotation, gd.oMg[j].translation)
            req, res = coal.DistanceRequest(), coal.DistanceResult()
            req.enable_signed_distance = True
            out[r, k] = coal.distance(gm.geometryObjects[i].geometry, ta, gb, tb, req, res)
    return out


# ------------------------------------------------------------ geometry
def test_the_shipped_panda_has_bodies_on_every_link_and_the_hand(panda):
    m = CollisionModel(panda)
    links = m.links
    assert links[:8] == [f"panda_link{i}" for i in range(8)] and "panda_hand" in links
    hand = [b for b in m.bodies if b.link == "panda_hand"]
    assert hand and all(b.frame == 6 for b in hand)  # fixed below link8, which joint 7 moves
    assert all(b.radius > 0 for b in m.bodies)


def test_the_urdf_geometries_become_bodies_that_contain_them(shapes_urdf):
    path, corners = shapes_urdf
    arm = SerialChain(str(path), "panda_link8")
    elements, skipped, adjacent = parse_collision(path, "panda_link8")
    assert skipped == ["finger"] and frozenset(("panda_hand", "finger")) in adjacent
    m = CollisionModel(arm)
    byname = {b.name: b for b in m.bodies}
    # the box on link6: every corner inside its capsule (distance to the segment <= radius)
    box = next(el for el in elements if el.link == "panda_link6" and el.geometry == "box")
    body = m.bodies[elements.index(box)]  # (bodies in the elements' order)
    h = 0.5 * np.array(box.size)
    pts = np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    pts = pts @ np.array(box.rot).T + np.array(box.trans)
    assert _segment_gap(pts, body).max() <= body.radius + 1e-12
    # the mesh on link3: every vertex inside its fitted capsule
    mesh = next(el for el in elements if el.link == "panda_link3" and el.geometry == "mesh")
    body = m.bodies[elements.index(mesh)]
    pts = corners @ np.array(mesh.rot).T + np.array(mesh.trans)
    assert _segment_gap(pts, body).max() <= body.radius + 1e-9
    # the URDF capsule and the sphere keep their sizes
    cap = next(el for el in elements if el.geometry == "capsule")
    assert m.bodies[elements.index(cap)].radius == 0.03 and m.bodies[elements.index(cap)].half == 0.025
    assert len(byname) == len(elements)
    assert any(b.half == 0 and b.radius == 0.06 for b in m.bodies if b.link == "panda_link5")


def _segment_gap(pts: np.ndarray, body) -> np.ndarray:
    a, b = body.ends()
    d = b - a
    s = np.clip(((pts - a) @ d) / max(d @ d, 1e-300), 0, 1)
    return np.linalg.norm(pts - (a + s[:, None] * d), axis=-1)


def test_bad_collision_geometry_is_one_line(tmp_path, panda):
    text = panda_urdf_path().read_text()
    bad = text.replace('<link name="panda_link2">', '<link name="panda_link2"><collision><geometry><cone radius="1"/></geometry></collision>')
    (tmp_path / "bad.urdf").write_text(bad)
    with pytest.raises(URDFError, match="panda_link2.*cone"):
        parse_collision(tmp_path / "bad.urdf", "panda_link8")
    neg = text.replace('<link name="panda_link2">', '<link name="panda_link2"><collision><geometry><sphere radius="-1"/></geometry></collision>')
    (tmp_path / "neg.urdf").write_text(neg)
    with pytest.raises(URDFError, match="positive"):
        parse_collision(tmp_path / "neg.urdf", "panda_link8")
    with pytest.raises(CollisionError, match="ignore_pairs\\[0\\].*nowhere"):
        CollisionModel(panda, ignore_pairs=[["panda_link1", "nowhere"]])


# ------------------------------------------------------------ scenes
def test_a_scene_reads_its_obstacles_in_urdf_conventions(tmp_path):
    (tmp_path / "s.yaml").write_text("obstacles:\n  - box: {size: [1, 2, 3], xyz: [0.1, 0.2, 0.3], rpy: [0.1, 0.2, 0.3]}\n"
                                     "    name: crate\n  - sphere: {radius: 0.5}\n")
    s = load_scene(tmp_path / "s.yaml")
    box, ball = s.obstacles
    assert box.name == "crate" and box.dims == (0.5, 1.0, 1.5) and ball.name == "sphere 1" and ball.xyz == (0.0, 0.0, 0.0)
    # rpy: Rz(y) Ry(p) Rx(r), against pinocchio's own
    assert np.allclose(rpy_matrix(0.1, 0.2, 0.3), pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), atol=1e-15)


@pytest.mark.parametrize("entry, msg", [
    ({"cone": {"radius": 1}}, r"obstacles\[0\]: needs one shape key"),
    ({"box": {"size": [1, -1, 1]}}, r"obstacles\[0\]: box sizes must be positive"),
    ({"sphere": {"radius": float("nan")}}, r"obstacles\[0\]: sphere.radius: expected finite"),
    ({"capsule": {"radius": 0.1}}, r"obstacles\[0\]: capsule needs length"),
    ({"sphere": {"radius": 0.1, "colour": 1}}, r"unknown sphere keys \['colour'\]"),
])
def test_a_bad_scene_entry_is_named(entry, msg):
    with pytest.raises(SceneError, match=msg):
        scene_from_dict({"obstacles": [entry]})


# ------------------------------------------------------------ distances
def _same_as_coal(m: CollisionModel, Q: np.ndarray, from_urdf: bool) -> None:
    ours, ref = m.distances(Q), _coal_distances(m, Q, from_urdf)
    both = (ours > 0) & (ref > 0)
    assert both.mean() > 0.5 and ((ours <= 0) & (ref <= 0)).any()
    assert np.abs(ours[both] - ref[both]).max() < 1e-9  # both exact where apart
    assert np.array_equal(ours > 0, ref > 0)  # the same verdicts
    # overlaps: a capsule or sphere pair's depth is exact in both; a box's is our deepest point
    caps = np.array([not (w and m.scene.obstacles[j].shape == "box") for _, j, w in m.pairs])
    over = (ours < 0) & (ref < 0) & caps[None, :]
    assert np.abs(ours[over] - ref[over]).max() < 1e-9


def test_the_shipped_panda_equals_coal_on_the_geometry_pinocchio_reads(panda):
    m = CollisionModel(panda, scene=scene_from_dict(SCENE))
    assert any(w for _, _, w in m.pairs) and any(not w for _, _, w in m.pairs)
    _same_as_coal(m, uniform_postures(panda, np.random.default_rng(3), 150), from_urdf=True)


def test_boxes_meshes_and_capsules_equal_coal_on_the_same_primitives(shapes_urdf):
    arm = SerialChain(str(shapes_urdf[0]), "panda_link8")
    m = CollisionModel(arm, scene=scene_from_dict(SCENE))
    _same_as_coal(m, uniform_postures(arm, np.random.default_rng(3), 100), from_urdf=False)


def test_a_segment_into_a_box_is_its_deepest_point():
    """The box distance against a dense search of the box's signed distance along the segment."""
    from scipy.optimize import minimize_scalar

    m = CollisionModel(SerialChain(str(panda_urdf_path()), "panda_link8"),
                       scene=scene_from_dict({"obstacles": [{"box": {"size": [0.4, 0.3, 0.2], "xyz": [0.5, 0.0, 0.3]}}]}))
    from mnn_torch.collision import _kernel

    rng = np.random.default_rng(5)
    h = np.array([0.2, 0.15, 0.1])
    ts = np.empty(_kernel._CANDIDATES)

    def sdf(p):
        q = np.abs(p) - h
        return np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0)

    for _ in range(200):
        a, d = rng.uniform(-0.4, 0.4, 3), rng.uniform(-0.5, 0.5, 3)
        got = _kernel.box_distance(a, d, h, ts)
        grid = np.linspace(0, 1, 2001)
        vals = [sdf(a + s * d) for s in grid]
        s0 = grid[np.argmin(vals)]
        assert got <= min(vals) + 1e-15  # the least value: no sampled point lower
        best = minimize_scalar(lambda s: sdf(a + s * d), bounds=(max(0, s0 - 1e-3), min(1, s0 + 1e-3)), method="bounded",
                               options={"xatol": 1e-13})
        want = min(best.fun, sdf(a), sdf(a + d))
        assert want - 1e-8 <= got <= want + 1e-12  # (a search meets a kink to about 1e-9)
    assert m.active


def test_clearance_is_the_least_distance_and_its_pair(panda):
    m = CollisionModel(panda, scene=scene_from_dict(SCENE))
    Q = uniform_postures(panda, np.random.default_rng(4), 500)
    c, arg = m.clearance(Q)
    D = m.distances(Q)
    assert np.array_equal(c, D.min(-1)) and np.array_equal(arg, D.argmin(-1))  # pruning hides nothing
    Q[0, 2] = np.nan
    c, arg = m.clearance(Q[:2])
    assert math.isnan(c[0]) and arg[0] == -1 and not m.free(Q[:1])[0]
    none = CollisionModel(panda, self_collision=False)
    assert not none.active and np.isinf(none.clearance(Q[1:3])[0]).all()


def test_the_margin_and_another_scene(panda):
    m = CollisionModel(panda)
    Q = uniform_postures(panda, np.random.default_rng(6), 300)
    c = m.clearance(Q)[0]
    wide = m.with_scene(None, margin=0.02)
    assert np.array_equal(wide.free(Q), c >= 0.02) and np.array_equal(m.free(Q), c >= 0)
    s = m.with_scene(scene_from_dict(SCENE))
    assert len(s.pairs) > len(m.pairs) and (s.clearance(Q)[0] <= c).all()


def test_the_ignore_list_is_the_pairs_never_or_always_in_collision(panda):
    rep = sampled_pairs(panda, samples=3000, seed=2)
    m = CollisionModel(panda)
    lo, hi = (np.array(v) for v in (panda.model.lower, panda.model.upper))
    Q = lo + (hi - lo) * np.random.default_rng(2).random((3000, panda.n))  # the sampler's draw, redone
    D = m.distances(Q) < 0
    links = [frozenset((m.bodies[i].link, m.bodies[j].link)) for i, j, _ in m.pairs]
    for key, hits in rep["counts"].items():
        cols = [k for k, pair in enumerate(links) if pair == frozenset(key.split("|"))]
        assert hits == int(D[:, cols].any(-1).sum())
    assert all(rep["counts"][f"{a}|{b}"] == 0 for a, b in rep["never"])
    assert all(rep["counts"][f"{a}|{b}"] == 3000 for a, b in rep["always"])
    ignore = rep["never"] + rep["always"]
    ignored = CollisionModel(panda, ignore_pairs=ignore)
    keep = [k for k, pair in enumerate(links) if pair not in {frozenset(p) for p in ignore}]
    assert len(ignored.pairs) == len(keep) and np.array_equal(ignored.free(Q), ~D[:, keep].any(-1))


def test_the_presets_ignore_list_is_the_sampled_one(panda):
    from mnn_torch.config import load_config

    rep = sampled_pairs(panda, samples=100_000, seed=0)
    for preset in ("panda-workspace", "panda-pose", "panda-position"):  # (one arm, one list)
        cfg = load_config(f"configs/{preset}.yaml")
        assert cfg.arm.collision.self_collision, preset
        assert sorted(map(sorted, cfg.arm.collision.ignore_pairs)) == sorted(map(sorted, rep["never"] + rep["always"])), preset


# ------------------------------------------------------------ solving
@pytest.fixture(scope="module")
def seeded_ik():
    import test_route

    arm = test_route.arm.__wrapped__()
    return test_route.ik.__wrapped__(arm)


@pytest.fixture(scope="module")
def solved(seeded_ik):
    """Whole-workspace targets from random seeds (half of them poses of free postures), solved
    without checking and with self-collision and the scene."""
    arm = seeded_ik.arm
    rng = np.random.default_rng(11)
    check = CollisionModel(arm, scene=load_scene(CELL))
    q = uniform_postures(arm, rng, 400)
    q = np.concatenate([q[check.free(q)][:30], q[~check.free(q)][:30]])
    x = arm.fk(torch.as_tensor(q)).numpy()
    seeds = uniform_postures(arm, rng, len(x))
    plain = seeded_ik.solve(x, seed=seeds, refine=True)
    out = seeded_ik.solve(x, seed=seeds, refine=True, scene=CELL, self_collision=True)
    return x, seeds, plain, out, check


def test_every_answer_marked_reachable_is_collision_free_by_coal_and_exact(seeded_ik, solved):
    x, seeds, plain, out, check = solved
    arm = seeded_ik.arm
    reach = out.reachable.numpy()
    assert reach.sum() >= 8 and plain.clearance is None and out.clearance is not None
    q = out.q.numpy()
    ref = _coal_distances(check, q, from_urdf=True)
    assert (ref[reach] > 0).all()  # coal: no reachable answer collides
    assert np.array_equal(out.clearance.numpy() >= 0, ref.min(-1) > 0)
    F = arm.extended_residual(out.q, out.q0, torch.as_tensor(x), torch.zeros(len(x), arm.r))
    assert F.norm(dim=-1).numpy()[reach].max() <= 1e-9  # exact, the condition met
    # answers already free are the plain solve's, bit for bit
    was_free = plain.reachable.numpy() & check.free(plain.q.numpy())
    assert np.array_equal(q[was_free], plain.q.numpy()[was_free])
    moved = reach & ~was_free
    assert moved.any()  # some colliding answers were replaced by a free solution


def test_the_others_are_named_or_a_free_pose_solution(seeded_ik, solved):
    x, seeds, plain, out, check = solved
    arm = seeded_ik.arm
    names = out.status_names()
    q = out.q.numpy()
    ref = _coal_distances(check, q, from_urdf=True)
    hit = np.array([s == "in_collision" for s in names])
    assert hit.any()
    for i in np.nonzero(hit)[0]:
        assert out.clearance[i] < 0 and out.contact[i] == check.pair_name(int(ref[i].argmin()))
    # z_not_attained with a free posture: the pose exact inside the limits
    free_pose = np.array([s == "z_not_attained" for s in names]) & (out.clearance.numpy() >= 0)
    if free_pose.any():
        e = arm.task_errors(out.q[free_pose], torch.as_tensor(x[free_pose]))
        assert float(e["position"].max()) <= 1e-9 and (ref[free_pose] > 0).all()
    assert all(c == "" for c, ok in zip(out.contact, out.clearance.numpy() >= 0) if ok)


def test_a_margin_keeps_every_reachable_answer_that_far(seeded_ik, solved):
    x, seeds, _, _, check = solved
    out = seeded_ik.solve(x[:30], seed=seeds[:30], refine=True, scene=CELL, self_collision=True, margin=0.004)
    ref = _coal_distances(check, out.q.numpy(), from_urdf=True)
    assert out.reachable.any() and (ref[out.reachable.numpy()] >= 0.004 - 1e-12).all()


def test_the_stream_flags_each_tick(seeded_ik, solved):
    from mnn_torch.runtime.stream import SeededStream

    x, seeds, _, _, check = solved
    stream = SeededStream(seeded_ik, collision=check)
    for i in range(6):
        q, info = stream(x[i], seed=seeds[i])
        c = check.clearance(q[None])[0][0]
        assert info.clearance == c and info.collision_free == (c >= 0)
    assert SeededStream(seeded_ik)(x[0], seed=seeds[0])[1].clearance is None


def test_a_planar_arm_or_a_bad_scene_is_refused(seeded_ik):
    with pytest.raises(SceneError, match="obstacles\\[0\\]"):
        seeded_ik.solve(np.zeros((1, 9)), seed=np.zeros(7), scene={"obstacles": [{"cone": {}}]})
    from mnn_torch.runtime.network_ik import NetworkIK
    from mnn_torch.kinematics.planar import PlanarArm

    planar = NetworkIK(torch.nn.Linear(3, 3), PlanarArm([1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="URDF arms"):
        planar.collision_model(None, None, True)


def test_the_collision_bench_counts_what_coal_counts(seeded_ik):
    from mnn_cli.bench.collision import bench_collision, collision_figures, free_postures
    from mnn_cli.bench.tables import collision_table

    r = bench_collision(seeded_ik, quick=True)
    figs = collision_figures(r)
    assert all(math.isfinite(v) for v in figs.values()) and r["ours"]["reachable_but_colliding"] == 0
    assert r["pairs"]["world"] == 8 * 3 and "collision-free" in "\n".join(collision_table(r))
    # the postures the targets come from are free by coal too
    model = CollisionModel(seeded_ik.arm, scene=load_scene(CELL))
    q = free_postures(model, np.random.default_rng(0), 20)
    assert (_coal_distances(model, q, from_urdf=True) > 0).all()


def test_a_path_is_checked_point_by_point(seeded_ik):
    from mnn_cli.bench.paths import random_paths

    arm = seeded_ik.arm
    P = random_paths(arm, np.random.default_rng(4), 1, knots=2)[0][:40]
    x = arm.fk(torch.as_tensor(P)).numpy()
    ball = {"obstacles": [{"sphere": {"radius": 0.03, "xyz": x[20, :3].tolist()}}]}  # on the flange at point 20
    plain = seeded_ik.solve_path(x, seed=P[0])
    out = seeded_ik.solve_path(x, seed=P[0], scene=ball, self_collision=False)
    assert plain.clearance is None and np.array_equal(out.q.numpy(), plain.q.numpy())  # marked, not searched
    check = CollisionModel(arm, self_collision=False, scene=scene_from_dict(ball))
    ref = _coal_distances(check, out.q.numpy(), from_urdf=True).min(-1)
    assert np.array_equal(out.clearance.numpy() >= 0, ref > 0)
    names, before = out.status_names(), plain.status_names()
    for s, b, d, c in zip(names, before, ref, out.contact):
        assert s == ("in_collision" if b == "reachable" and d <= 0 else b) and (c == "") == (d > 0)
    assert (ref > 0).any() and (ref <= 0).any()


def test_the_tracking_law_counts_the_ticks_in_collision(panda):
    from mnn_torch.paper.control.plant import IdealPlant
    from mnn_torch.paper.control.track import LoopPath, SeededRate, exact_answers, run_track

    home = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], dtype=torch.float64)
    _, R0 = panda.fk_pose(home)
    short = LoopPath([0.4, 0.0, 0.5], (0.03, 0.05), [0, 0, 1], [0, 1, 0], 10.0, 0.5, 0.05, R0)

    def run(check):
        law = {"exact": SeededRate(exact_answers(panda), 20.0, 40.0, 2e-3)}
        return run_track(panda, short, law, home, IdealPlant(7, 2e-3), collision=check)

    def wall(y):  # a wall whose face is the plane y = const, beyond the loop
        return CollisionModel(panda, self_collision=False,
                              scene=scene_from_dict({"obstacles": [{"box": {"size": [2, 0.1, 2], "xyz": [0.4, y + 0.05, 0.5]}}]}))

    q = run(None).traces["exact"].q
    lo, hi = 0.0, 1.0  # the face where about half the ticks touch
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if (~wall(mid).free(q)).mean() > 0.5 else (lo, mid)
    check = wall(lo)
    res = run(check)
    m, sim = res.metrics["exact"], res.traces["exact"]
    ref = _coal_distances(check, sim.q, from_urdf=True).min(-1)
    assert m["ticks_in_collision"] == int((ref <= 0).sum()) and 0 < m["ticks_in_collision"] < len(sim.q)
    assert (m["clearance_min_m"] < 0) == (ref.min() <= 0)


def test_a_urdf_without_collision_geometry_is_one_line(tmp_path):
    text = re.sub(r"<collision>.*?</collision>", "", panda_urdf_path().read_text(), flags=re.S)
    (tmp_path / "bare.urdf").write_text(text)
    arm = SerialChain(str(tmp_path / "bare.urdf"), "panda_link8")
    with pytest.raises(CollisionError, match="no link from panda_link0 to panda_link8 has <collision> geometry"):
        CollisionModel(arm)
    assert not CollisionModel(arm, self_collision=False).active  # (nothing asked, nothing to say)
