"""``godeform.Hand``: the Shadow Hand of assets/hands/shadow read from MJCF, its forward
kinematics against MuJoCo's own (``mujoco`` from PyPI) on random configurations and
wrist poses, its derivatives against finite differences, and bad files refused by name;
grasp synthesis: the energy's gradient against finite differences, grasps on a sphere
and a box that hold in MuJoCo, the simulation protocol of scripts/grasp_sim.py against
free fall, CoACD's pieces, and bad objects refused."""

import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

import godeform

ROOT = Path(__file__).resolve().parents[2]
SHADOW = ROOT / "assets" / "hands" / "shadow" / "hand.xml"
sys.path.insert(0, str(ROOT / "scripts"))
import grasp_sim  # noqa: E402


@pytest.fixture(scope="module")
def both():
    return godeform.Hand(SHADOW), mujoco.MjModel.from_xml_path(str(SHADOW))


def random_pose(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    pose = np.eye(4)
    pose[:3, :3] = q
    pose[:3, 3] = rng.normal(size=3) * 0.3
    return pose


def random_q(hand, rng):
    lo, hi = hand.joint_ranges.T
    return rng.uniform(lo, hi)


def test_the_shadow_hand_has_mujocos_joints_and_limits(both):
    hand, model = both
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
    assert hand.joint_names == names and len(names) == 24
    np.testing.assert_allclose(hand.joint_ranges, model.jnt_range, rtol=0, atol=1e-12)
    bodies = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, model.nbody)]
    assert hand.body_names == bodies
    assert hand.body_parents == [int(p) - 1 for p in model.body_parentid[1:]]


def test_forward_kinematics_matches_mujoco_on_random_configurations(both):
    hand, model = both
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for trial in range(50):
        q = random_q(hand, rng)
        # MuJoCo's frames are in its world, which is the hand's file frame; ours are
        # moved by the wrist pose, so MuJoCo's are compared after the same move.
        pose = np.eye(4) if trial == 0 else random_pose(rng)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        ours = hand.forward(pose, q)
        for b in range(1, model.nbody):
            theirs = np.eye(4)
            theirs[:3, :3] = data.xmat[b].reshape(3, 3)
            theirs[:3, 3] = data.xpos[b]
            np.testing.assert_allclose(ours[b - 1], pose @ theirs, rtol=0, atol=1e-9,
                                       err_msg=f"trial {trial}, body {hand.body_names[b - 1]}")


def test_point_derivatives_match_finite_differences(both):
    hand, _ = both
    rng = np.random.default_rng(1)
    for _ in range(10):
        pose, q = random_pose(rng), random_q(hand, rng)
        body = int(rng.integers(len(hand.body_names)))
        local = tuple(rng.normal(size=3) * 0.02)
        p, jac = hand.point_jacobian(pose, q, body, local)
        assert jac.shape == (3, 6 + len(q))
        np.testing.assert_allclose(p, (hand.forward(pose, q)[body] @ np.append(local, 1))[:3], atol=1e-12)
        h = 1e-6
        for k in range(6 + len(q)):
            (plus, qp), (minus, qm) = stepped(pose, q, k, h), stepped(pose, q, k, -h)
            fd = (hand.point_jacobian(plus, qp, body, local)[0] - hand.point_jacobian(minus, qm, body, local)[0]) / (2 * h)
            np.testing.assert_allclose(jac[:, k], fd, rtol=0, atol=1e-7, err_msg=f"column {k}")


def stepped(pose, q, k, h):
    """The configuration moved by h along parameter k (the jacobian's column order:
    wrist translation, a rotation about the wrist origin applied on the left, joints)."""
    pose, q = pose.copy(), q.copy()
    if k < 3:
        pose[k, 3] += h
    elif k < 6:
        pose[:3, :3] = rotation(np.eye(3)[k - 3], h) @ pose[:3, :3]
    else:
        q[k - 6] += h
    return pose, q


def rotation(axis, angle):
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_bad_hand_files_are_refused_naming_the_file_and_element(tmp_path, both):
    hand, _ = both
    cases = {
        "not_xml.xml": ("<mujoco><body", "MJCF"),
        "no_hand.xml": ("<mujoco><worldbody><body name='b'><geom size='0.1'/></body></worldbody></mujoco>", "not a hand"),
        "ball.xml": ("<mujoco><worldbody><body name='b'><joint name='j' type='ball'/><geom size='0.1'/></body></worldbody></mujoco>", "type=\"ball\""),
        "bad_class.xml": ("<mujoco><worldbody><body><joint class='nope'/></body></worldbody></mujoco>", "class \"nope\" is not defined"),
        "bad_number.xml": ("<mujoco><worldbody><body pos='0 x 0'><joint/></body></worldbody></mujoco>", "pos=\"0 x 0\""),
        "two_orientations.xml": ("<mujoco><worldbody><body quat='1 0 0 0' euler='0 0 0'><joint/></body></worldbody></mujoco>", "orientation twice"),
        "missing_mesh.xml": ("<mujoco><worldbody><body><joint/><geom type='mesh' mesh='m'/></body></worldbody></mujoco>", "mesh \"m\""),
        "loop.xml": ("<mujoco><include file='loop.xml'/></mujoco>", "nest deeper"),
        "huge.xml": ("<mujoco><worldbody><body pos='0 1e7 0'><joint/></body></worldbody></mujoco>", "within"),
    }
    for name, (text, why) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(ValueError, match=why) as e:
            godeform.Hand(path)
        assert name in str(e.value), str(e.value)
    with pytest.raises(OSError):
        godeform.Hand(tmp_path / "absent.xml")
    rng = np.random.default_rng(2)
    with pytest.raises(ValueError, match="24 joints"):
        hand.forward(np.eye(4), np.zeros(3))
    with pytest.raises(ValueError, match="rigid"):
        hand.forward(np.eye(4) * 2, random_q(hand, rng))


def test_surface_points_lie_on_mujocos_collision_geoms_and_pads_face_the_palm(both):
    """Every surface point, moved by our kinematics, lies on the MuJoCo geom it names
    (distance to the capsule's segment, the box's faces, the sphere, within 1e-9 m, its
    normal the shape's), every collision geom has points, and the contact candidates
    are on the fingers' and the palm's inner side (MuJoCo's touch sensor sites)."""
    hand, model = both
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    q = random_q(hand, rng)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    frames = hand.forward(np.eye(4), q)
    body, geom, local, normal = hand.surface_points(0.004)
    world = np.einsum("kij,kj->ki", frames[body][:, :3, :3], local) + frames[body][:, :3, 3]
    world_n = np.einsum("kij,kj->ki", frames[body][:, :3, :3], normal)
    collision = [g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]]
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in collision]
    assert len(set(geom)) == len(collision)
    ours = sorted(set(geom))
    checked = 0
    for ours_g, g in zip(ours, collision):
        k = geom == ours_g
        assert model.geom_bodyid[g] - 1 == body[k][0], names
        x = (world[k] - data.geom_xpos[g]) @ data.geom_xmat[g].reshape(3, 3)
        n = world_n[k] @ data.geom_xmat[g].reshape(3, 3)
        size, kind = model.geom_size[g], model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            axis = np.clip(x[:, 2], -size[1], size[1])
            radial = x - np.outer(axis, [0, 0, 1])
            np.testing.assert_allclose(np.linalg.norm(radial, axis=1), size[0], atol=1e-9)
            np.testing.assert_allclose(n, radial / size[0], atol=1e-9)
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            np.testing.assert_allclose(np.max(np.abs(x) - size, axis=1), 0, atol=1e-9)
            assert np.all(np.abs(np.sum(n * np.sign(x) * (np.abs(np.abs(x) - size) < 1e-9), axis=1) - 1) < 1e-9)
        elif kind == mujoco.mjtGeom.mjGEOM_MESH:
            # MuJoCo moves a mesh to its inertial frame: compare with its own vertices.
            start, count = model.mesh_vertadr[model.geom_dataid[g]], model.mesh_vertnum[model.geom_dataid[g]]
            verts = model.mesh_vert[start:start + count]
            lo, hi = verts.min(0), verts.max(0)
            assert np.all(x >= lo - 1e-6) and np.all(x <= hi + 1e-6), names[collision.index(g)]
        else:
            raise AssertionError(f"untested geom type {kind}")
        checked += 1
    assert checked == len(collision)

    cb, _, cl, cn = hand.contact_candidates(0.004)
    names = hand.body_names
    tips = {"robot0:ffdistal", "robot0:mfdistal", "robot0:rfdistal", "robot0:lfdistal", "robot0:thdistal", "robot0:palm"}
    assert tips <= {names[b] for b in cb}
    assert not {"robot0:forearm", "robot0:wrist"} & {names[b] for b in cb}
    # A fingertip's candidates face its touch sensor site (the pad) in the link frame.
    for finger in ("ff", "mf", "rf", "lf", "th"):
        b = names.index(f"robot0:{finger}distal")
        site = model.site_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"robot0:Tch_{finger}tip")]
        pad = cn[cb == b].mean(0)
        pad /= np.linalg.norm(pad)
        lateral = np.array([site[0], site[1], 0.0])
        assert pad @ lateral / np.linalg.norm(lateral) > 0.8, (finger, pad, site)


def sphere_object(radius, n=1500):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    a = np.pi * (3 - np.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    normals = np.stack([r * np.cos(a), r * np.sin(a), z], 1)
    return normals * radius, normals


def sphere_mesh(radius):
    """An icosphere's (vertices float64, faces uint32), for ``mesh=``."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.uint32)


@pytest.mark.parametrize("surface", ["points", "mesh"])
def test_grasp_energy_gradient_matches_finite_differences(both, surface):
    """Central differences of the energy against its gradient around a grasp, with the
    penetration measured to the points' tangent planes or to the object's mesh."""
    hand, _ = both
    points, normals = sphere_object(0.04)
    contact = (points[:, 0] > 0).astype(np.float64)
    mesh = sphere_mesh(0.04) if surface == "mesh" else None
    g = hand.grasp(points, normals, contact, starts=1, iterations=5, seed=3, mesh=mesh)
    rng = np.random.default_rng(4)
    checked = {k: 0 for k in ("contact", "facing", "closure", "penetration", "self_collision")}
    for trial in range(6):
        pose = g["root"].copy()
        pose[:3, 3] += rng.normal(size=3) * 0.004
        q = np.clip(g["q"] + rng.normal(size=len(g["q"])) * 0.05, *hand.joint_ranges.T)
        # Joint limits are handled by projection, not by the energy: stay inside them.
        lo, hi = hand.joint_ranges.T
        q = np.clip(q, lo + 1e-4, hi - 1e-4)
        e, grad, terms = hand.grasp_energy(pose, q, points, normals, contact, mesh=mesh)
        for name in checked:
            checked[name] += terms[name] > 0
        # The mesh's distances are single precision (parry): a wider step, a looser match.
        h, rtol = 1e-7, 1e-4
        for k in range(6 + len(q)):
            (plus, qp), (minus, qm) = stepped(pose, q, k, h), stepped(pose, q, k, -h)
            ep = hand.grasp_energy(plus, qp, points, normals, contact, mesh=mesh)[0]
            em = hand.grasp_energy(minus, qm, points, normals, contact, mesh=mesh)[0]
            fd = (ep - em) / (2 * h)
            assert abs(fd - grad[k]) <= rtol * max(1.0, abs(grad[k])) + 1e-6, (trial, k, fd, grad[k])
    # The check covered the terms that carry the grasp (and, on the mesh, penetration).
    assert checked["contact"] and checked["facing"] and checked["closure"], checked
    assert surface == "points" or checked["penetration"], checked


def box_object(half, spacing=0.004):
    """Points on a box of half-sizes `half`, about `spacing` apart, with face normals."""
    points, normals = [], []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        gu = np.arange(-half[u] + spacing / 2, half[u], spacing)
        gv = np.arange(-half[v] + spacing / 2, half[v], spacing)
        uu, vv = np.meshgrid(gu, gv)
        for sign in (-1, 1):
            p = np.zeros((uu.size, 3))
            p[:, axis] = sign * half[axis]
            p[:, u], p[:, v] = uu.ravel(), vv.ravel()
            n = np.zeros_like(p)
            n[:, axis] = sign
            points.append(p)
            normals.append(n)
    return np.concatenate(points), np.concatenate(normals)


@pytest.mark.parametrize("kind", ["sphere", "box"])
def test_grasps_synthesised_on_a_sphere_and_a_box_hold_in_mujoco(both, kind):
    """Seeds 0-3 on a 7 cm ball and 0-7 on a 5 x 5 x 8 cm box: every grasp barely inside
    the object, and some hold against the six pulls of scripts/grasp_sim.py: at least
    three of the ball's, at least one of the box's (over eight seeds 7 and 1 hold;
    docs/GRASPS.md)."""
    import trimesh

    hand, _ = both
    if kind == "sphere":
        points, normals = sphere_object(0.035)
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.035)
    else:
        half = np.array([0.025, 0.025, 0.04])
        points, normals = box_object(half)
        mesh = trimesh.creation.box(extents=2 * half)
    pieces = grasp_sim.convex_pieces(mesh.vertices, mesh.faces, convex=True)
    held = []
    for seed in range(4 if kind == "sphere" else 8):
        g = hand.grasp(points, normals, np.ones(len(points)), seed=seed)
        assert g["penetration"] < 0.003, (seed, g["penetration"])
        held.append(grasp_sim.simulate(SHADOW, grasp_sim.from_synthesis(hand, g), pieces)["success"])
    assert sum(held) >= (3 if kind == "sphere" else 1), held


def test_the_simulation_lets_an_ungrasped_object_fall_as_physics_says():
    """The protocol's pull on an object the hand does not touch: it moves as a free
    body under its weight, 0.5 g t^2 in each pull (semi-implicit Euler's error is one
    step's worth), and the grasp is reported as slipping."""
    import trimesh

    box = trimesh.creation.box(extents=[0.04, 0.04, 0.04])
    far = np.eye(4)
    far[:3, 3] = [0.0, 0.0, -1.0]  # a metre below the hand's frame, out of its reach
    hand = godeform.Hand(SHADOW)
    grasp = {
        "object_from_hand": np.linalg.inv(far).tolist(),
        "joints": dict.fromkeys(hand.joint_names, 0.0),
        "close": dict.fromkeys(hand.joint_names, 0.0),
    }
    pieces = grasp_sim.convex_pieces(box.vertices, box.faces, convex=True)
    # Without every_pull the protocol stops at the first pull that moves it away.
    assert len(grasp_sim.simulate(SHADOW, grasp, pieces)["moved"]) == 1
    result = grasp_sim.simulate(SHADOW, grasp, pieces, every_pull=True)
    assert not result["success"]
    assert result["settle_drift"] < 1e-9
    expected = 0.5 * 9.81 * grasp_sim.PULL**2
    np.testing.assert_allclose(result["moved"], expected, rtol=5e-3)


def test_coacd_splits_a_concave_shape_into_convex_pieces():
    import trimesh

    a = trimesh.creation.box(extents=[0.1, 0.02, 0.02])
    b = trimesh.creation.box(extents=[0.02, 0.1, 0.02])
    b.apply_translation([0.04, 0.04, 0.0])
    l_shape = trimesh.util.concatenate([a, b])
    pieces = grasp_sim.convex_pieces(l_shape.vertices, l_shape.faces)
    assert len(pieces) >= 2
    for v, f in pieces:
        hull = trimesh.Trimesh(v, f).convex_hull
        assert trimesh.Trimesh(v, f).volume == pytest.approx(hull.volume, rel=0.05)


def test_bad_objects_and_hands_are_refused_by_name(both, tmp_path):
    hand, _ = both
    points, normals = sphere_object(0.04, n=200)
    with pytest.raises(ValueError, match="contact map.*empty"):
        hand.grasp(points, normals, np.zeros(len(points)))
    with pytest.raises(ValueError, match="no points"):
        hand.grasp(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    with pytest.raises(ValueError, match="normals"):
        hand.grasp(points, normals[:10], np.ones(len(points)))
    with pytest.raises(ValueError, match="object normal 3"):
        n = normals.copy()
        n[3] = 0
        hand.grasp(points, n, np.ones(len(points)))
    with pytest.raises(ValueError, match="over the 2000000 allowed"):
        hand.surface_points(1e-6)
    with pytest.raises(ValueError, match='no weight named "grip"'):
        hand.grasp(points, normals, np.ones(len(points)), weights={"grip": 1.0})
    with pytest.raises(ValueError, match="closure must be a finite value"):
        hand.grasp(points, normals, np.ones(len(points)), weights={"closure": -1.0})
    with pytest.raises(ValueError, match="contact value 5"):
        c = np.ones(len(points))
        c[5] = np.nan
        hand.grasp(points, normals, c)
    vertices, faces = sphere_mesh(0.04)
    with pytest.raises(ValueError, match="object mesh face 2: names a vertex beyond"):
        bad = faces.copy()
        bad[2, 1] = len(vertices)
        hand.grasp(points, normals, np.ones(len(points)), mesh=(vertices, bad))
    with pytest.raises(ValueError, match="object mesh: has no faces"):
        hand.grasp(points, normals, np.ones(len(points)), mesh=(vertices, faces[:0]))
    with pytest.raises(TypeError, match="mesh faces must have dtype uint32"):
        hand.grasp(points, normals, np.ones(len(points)), mesh=(vertices, faces.astype(np.int64)))
    body = "<worldbody><body name='b'><joint name='j' range='{}' limited='true'/><geom size='0.1'/></body></worldbody>"
    for name, text, why in [
        ("range.xml", body.format("1 0"), 'joint name="j">: range 1 0 is empty'),
        ("tendon.xml", body.format("0 1") + "<tendon><fixed name='t' limited='true' range='2 3'><joint joint='j' coef='1'/></fixed></tendon>", "tendon t.*cannot meet"),
    ]:
        path = tmp_path / name
        path.write_text(f"<mujoco>{text}</mujoco>")
        with pytest.raises(ValueError, match=why) as e:
            godeform.Hand(path)
        assert name in str(e.value)
