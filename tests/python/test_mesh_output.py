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
        report = deform(tmp_path, ext)
        assert report["results"][0]["mesh"] == str(tmp_path / f"mesh.{ext}")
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
