"""`godeform deform --mesh-out`: the deformed template mesh read back by trimesh and
Open3D in each output format (PLY, OBJ, GLB), with the same vertices, faces and
correspondence colours in all three, passing through the deformed points (distances by
Open3D's own query), and refused with a clear message where the
template has no surface. The mesh writers' round trip through godeform's own readers is
in crates/godeform-core/tests/mesh_formats.rs."""

import json
import subprocess
from pathlib import Path

import numpy as np
import plyfile
import pytest
import trimesh

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "godeform"


def godeform(*args):
    if not BINARY.exists():
        pytest.skip(f"{BINARY} is not built (bash scripts/setup.sh builds it)")
    return subprocess.run([str(BINARY), *map(str, args)], capture_output=True, text=True, cwd=ROOT)


def deform(tmp_path, ext, *extra):
    out = godeform(
        "deform", "--template", "assets/templates/mug/mug_0000",
        "--image", "assets/examples/mug/rgb.png", "--device", "cpu",
        "--out", tmp_path / "points.ply", "--mesh-out", tmp_path / f"mesh.{ext}",
        "--format", "json", *extra,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_the_mesh_reads_the_same_in_every_format_and_passes_through_the_points(tmp_path):
    import open3d

    meshes = {}
    for ext in ["ply", "obj", "glb"]:
        report = deform(tmp_path, ext, "--render", tmp_path / "panel.png")
        result = report["results"][0]
        assert result["mesh"] == str(tmp_path / f"mesh.{ext}")
        # Every file written is listed, in the order written, and is there.
        assert result["files"] == [str(tmp_path / n) for n in ["points.ply", f"mesh.{ext}", "panel.png"]]
        assert all(Path(f).is_file() for f in result["files"])
        loaded = trimesh.load(str(tmp_path / f"mesh.{ext}"), process=False, force="mesh")
        meshes[ext] = loaded
    ply, obj, glb = meshes["ply"], meshes["obj"], meshes["glb"]
    assert len(ply.vertices) > 1000 and len(ply.faces) > 2000
    for other in (obj, glb):
        np.testing.assert_allclose(other.vertices, ply.vertices, atol=1e-6)
        np.testing.assert_array_equal(other.faces, ply.faces)
        # Colours: bytes in PLY, 0..1 in OBJ and GLB, read back as bytes by trimesh.
        np.testing.assert_allclose(
            other.visual.vertex_colors[:, :3].astype(int), ply.visual.vertex_colors[:, :3].astype(int), atol=1
        )
    colours = ply.visual.vertex_colors[:, :3]
    assert colours.min() >= 40 and colours.max() <= 240 and len(np.unique(colours, axis=0)) > 100

    # The deformed points lie on the deformed surface (the points' term of the solve),
    # by Open3D's distance query.
    points = np.stack([plyfile.PlyData.read(str(tmp_path / "points.ply"))["vertex"][a] for a in "xyz"], 1)
    scene = open3d.t.geometry.RaycastingScene()
    scene.add_triangles(open3d.t.geometry.TriangleMesh.from_legacy(open3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))))
    distance = scene.compute_distance(open3d.core.Tensor(points.astype(np.float32))).numpy()
    diagonal = np.linalg.norm(ply.bounds[1] - ply.bounds[0])
    assert np.median(distance) < 0.01 * diagonal, np.median(distance)

    # Open3D's mesh reader keeps the vertex colours of the PLY.
    o3d = open3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    assert len(o3d.vertices) == len(ply.vertices) and o3d.has_vertex_colors()
    np.testing.assert_allclose(np.asarray(o3d.vertex_colors) * 255, colours, atol=0.6)


def test_a_template_without_a_surface_is_refused_with_what_to_do(tmp_path):
    cloud = tmp_path / "cloud.ply"
    # A point-only PLY: the template's points without faces.
    data = plyfile.PlyData.read(str(ROOT / "assets/templates/mug/mug_0000/points.ply"))
    xyz = np.array([tuple(v) for v in zip(*(data["vertex"][a] for a in "xyz"))], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    plyfile.PlyData([plyfile.PlyElement.describe(xyz, "vertex")]).write(str(cloud))
    out = godeform(
        "deform", "--template", cloud, "--image", "assets/examples/mug/rgb.png",
        "--out", tmp_path / "d.ply", "--mesh-out", tmp_path / "m.ply",
    )
    assert out.returncode == 2 and "--template-mesh" in out.stderr, out.stderr
    # With its mesh given, it works.
    out = godeform(
        "deform", "--template", cloud, "--image", "assets/examples/mug/rgb.png",
        "--out", tmp_path / "d.ply", "--mesh-out", tmp_path / "m.ply",
        "--template-mesh", "assets/templates/mug/mug_0000/mesh.ply",
    )
    assert out.returncode == 0, out.stderr
    assert len(trimesh.load(str(tmp_path / "m.ply"), process=False).faces) > 0
    # A format it cannot write.
    out = godeform(
        "deform", "--template", "assets/templates/mug/mug_0000", "--image", "assets/examples/mug/rgb.png",
        "--out", tmp_path / "d.ply", "--mesh-out", tmp_path / "m.stl",
    )
    assert out.returncode == 2 and "expected .ply, .obj, .glb" in out.stderr, out.stderr


def arap_energy(rest, x, edges):
    """ARAP with uniform weights over directed `edges` (both ways), each vertex's rotation
    optimal (numpy SVD with the reflection fix), and its gradient with the rotations held."""
    n = len(rest)
    e, e2 = rest[edges[:, 0]] - rest[edges[:, 1]], x[edges[:, 0]] - x[edges[:, 1]]
    s = np.zeros((n, 3, 3))
    np.add.at(s, edges[:, 0], e[:, :, None] * e2[:, None, :])
    u, _, vt = np.linalg.svd(s)
    r = vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)
    flip = np.linalg.det(r) < 0
    u[flip, :, -1] *= -1
    r = vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)
    residual = e2 - np.einsum("kij,kj->ki", r[edges[:, 0]], e)
    gradient = np.zeros_like(x)
    np.add.at(gradient, edges[:, 0], 2 * residual)
    np.add.at(gradient, edges[:, 1], -2 * residual)
    return (residual**2).sum(), gradient


def test_bound_mesh_minimises_its_energy_by_an_independent_computation():
    """On a bumpy grid whose bound points are some of its vertices (no splitting, no
    pull), godeform's result is where scipy's L-BFGS on the energy written in numpy
    finds nothing lower, and the numpy gradient vanishes there."""
    from scipy.optimize import minimize

    import godeform

    rng = np.random.default_rng(3)
    side = 8
    i, j = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    rest = np.stack([i.ravel() * 0.1, rng.uniform(0, 0.03, side * side), j.ravel() * 0.1], 1).astype(np.float32)
    v = (i * side + j)[:-1, :-1].ravel()
    faces = np.concatenate([np.stack([v, v + 1, v + side], 1), np.stack([v + 1, v + side + 1, v + side], 1)]).astype(np.uint32)
    chosen = rng.choice(side * side, 20, replace=False)
    points = rest[chosen]
    for rigidity in [0.1, 1.0]:
        bound = godeform.BoundMesh(rest, faces, points, max_edge=1e6, rigidity=rigidity, anchor=0.0, iterations=5000, tolerance=1e-14)
        np.testing.assert_array_equal(bound.vertices, rest)
        target = points + np.stack([np.zeros(20), 0.4 * points[:, 0] ** 2, 0.2 * points[:, 0] * points[:, 2]], 1).astype(np.float32)
        x, energy = bound.deform(target)
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
        edges = np.unique(np.sort(edges, 1), axis=0)
        edges = np.concatenate([edges, edges[:, ::-1]])

        def total(flat):
            y = flat.reshape(-1, 3)
            a, ga = arap_energy(rest.astype(np.float64), y, edges)
            d = y[chosen] - target
            g = rigidity * ga
            np.add.at(g, chosen, 2 * d)
            return (d**2).sum() + rigidity * a, g.ravel()

        e_godeform, g = total(x.astype(np.float64).ravel())
        assert abs(e_godeform - energy) <= 1e-5 * e_godeform
        assert np.abs(g).max() < 1e-3 * np.abs(target - points).max()
        best = minimize(total, x.astype(np.float64).ravel(), jac=True, method="L-BFGS-B", options={"maxiter": 2000, "gtol": 1e-12})
        assert best.fun >= e_godeform * (1 - 1e-4), (best.fun, e_godeform)
