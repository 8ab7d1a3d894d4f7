//! The mesh readers (STL, OFF, AC3D, glTF) on random meshes and hierarchies: each file
//! is written here from known geometry (independently of the readers), read back, and
//! compared triangle by triangle with the geometry it was written from, with every
//! transform composed here in f64. trimesh reads the same files in
//! tests/python/test_mesh_formats.py.

use godeform_core::io::{MeshFile, ac3d, gltf, off, read_mesh_file, stl};
use godeform_core::rng::Rng;

/// A random closed-ish triangle soup: `n` triangles over `v` shared random vertices.
fn random_mesh(rng: &mut Rng, v: usize, n: usize) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let points: Vec<[f64; 3]> = (0..v)
        .map(|_| [(); 3].map(|_| (rng.next_f64() * 2.0 - 1.0) * 10.0))
        .collect();
    let faces = (0..n)
        .map(|_| {
            loop {
                let f = [(); 3].map(|_| rng.below(v as u64) as u32);
                if f[0] != f[1] && f[1] != f[2] && f[0] != f[2] {
                    break f;
                }
            }
        })
        .collect();
    (points, faces)
}

/// Every face of `file` as its three corners, in the file's winding.
fn triangles(file: &MeshFile) -> Vec<[[f32; 3]; 3]> {
    (0..file.mesh.faces.len())
        .map(|f| file.mesh.corners(f).map(|p| p.to_array()))
        .collect()
}

fn assert_triangles_close(got: &[[[f32; 3]; 3]], want: &[[[f64; 3]; 3]], tol: f64) {
    assert_eq!(got.len(), want.len(), "face count");
    for (f, (g, w)) in got.iter().zip(want).enumerate() {
        for c in 0..3 {
            for k in 0..3 {
                let d = (f64::from(g[c][k]) - w[c][k]).abs();
                assert!(
                    d <= tol * (1.0 + w[c][k].abs()),
                    "face {f} corner {c}: {g:?} vs {w:?}"
                );
            }
        }
    }
}

fn soup(points: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<[[f64; 3]; 3]> {
    faces
        .iter()
        .map(|f| f.map(|i| points[i as usize]))
        .collect()
}

#[test]
fn stl_binary_and_ascii_read_back_the_triangles_they_hold() {
    let mut rng = Rng::new(1);
    for trial in 0..5 {
        let (points, faces) = random_mesh(&mut rng, 40, 60);
        // Round to f32 first: STL stores f32, so the expected corners are those values.
        let points: Vec<[f64; 3]> = points
            .iter()
            .map(|p| p.map(|x| f64::from(x as f32)))
            .collect();
        let want = soup(&points, &faces);
        let mut binary = if trial % 2 == 0 {
            b"solid looks like text".to_vec()
        } else {
            Vec::new()
        };
        binary.resize(80, 0);
        binary.extend_from_slice(&(faces.len() as u32).to_le_bytes());
        let mut ascii = String::from("solid random\n");
        for t in &want {
            binary.extend_from_slice(&[0; 12]);
            ascii += "  facet normal 0 0 0\n    outer loop\n";
            for p in t {
                for x in p {
                    binary.extend_from_slice(&(*x as f32).to_le_bytes());
                }
                ascii += &format!(
                    "      vertex {:e} {:e} {:e}\n",
                    p[0] as f32, p[1] as f32, p[2] as f32
                );
            }
            binary.extend_from_slice(&[0, 0]);
            ascii += "    endloop\n  endfacet\n";
        }
        ascii += "endsolid random\n";
        for bytes in [binary, ascii.into_bytes()] {
            let file = stl::parse_stl(&bytes).unwrap();
            assert_triangles_close(&triangles(&file), &want, 0.0);
            // Welded: as many vertices as the distinct corners used.
            let mut used: Vec<u32> = faces.iter().flatten().copied().collect();
            used.sort_unstable();
            used.dedup();
            assert_eq!(file.mesh.vertices.len(), used.len());
        }
    }
}

#[test]
fn stl_errors_name_the_triangle_or_line() {
    let mut cut = vec![0u8; 80];
    cut.extend_from_slice(&3u32.to_le_bytes());
    cut.extend_from_slice(&[0; 60]);
    let e = stl::parse_stl(&cut).unwrap_err().to_string();
    assert!(
        e.contains("declares 3 triangles") && e.contains("234 bytes"),
        "{e}"
    );
    let e = stl::parse_stl(b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 4") && e.contains("3 coordinates"), "{e}");
    let e = stl::parse_stl(b"solid x\nouter loop\nvertex 0 0 0\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("ends inside"), "{e}");
}

#[test]
fn off_reads_polygons_as_fans_with_comments_colours_and_modelnets_joined_header() {
    let mut rng = Rng::new(2);
    for joined in [false, true] {
        let (points, _) = random_mesh(&mut rng, 30, 0);
        let points: Vec<[f64; 3]> = points
            .iter()
            .map(|p| p.map(|x| f64::from(x as f32)))
            .collect();
        // Random convex-index polygons of 3 to 6 corners (distinct indices).
        let mut polygons = Vec::new();
        for _ in 0..20 {
            let k = 3 + rng.below(4) as usize;
            let mut p: Vec<u32> = Vec::new();
            while p.len() < k {
                let i = rng.below(30) as u32;
                if !p.contains(&i) {
                    p.push(i);
                }
            }
            polygons.push(p);
        }
        let counts = format!("{} {} 0", points.len(), polygons.len());
        let mut text = if joined {
            format!("OFF{counts}\n")
        } else {
            format!("OFF\n# made here\n{counts}\n")
        };
        for p in &points {
            text += &format!(
                "{:e} {:e} {:e} 0.5 0.5 0.5 1\n",
                p[0] as f32, p[1] as f32, p[2] as f32
            );
        }
        let mut want = Vec::new();
        for p in &polygons {
            text += &format!(
                "{} {} 255 0 0\n",
                p.len(),
                p.iter().map(u32::to_string).collect::<Vec<_>>().join(" ")
            );
            for t in 1..p.len() - 1 {
                want.push([p[0], p[t], p[t + 1]].map(|i| points[i as usize]));
            }
        }
        let file = off::parse_off(text.as_bytes()).unwrap();
        assert_triangles_close(&triangles(&file), &want, 0.0);
    }
    let e = off::parse_off(b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 6") && e.contains("7 is out of range"),
        "{e}"
    );
    let e = off::parse_off(b"OFF\n3 1 0\n0 0 0\n1 0 0\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("vertex 2 of the 3"), "{e}");
}

/// A random rotation (from a random unit quaternion), as a row-major 3x3 in f64.
fn random_rotation(rng: &mut Rng) -> [[f64; 3]; 3] {
    let q: [f64; 4] = [(); 4].map(|_| rng.normal());
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    let [w, x, y, z] = q.map(|v| v / n);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// An affine map in f64: `p -> r p + t`.
#[derive(Clone, Copy)]
struct Affine {
    r: [[f64; 3]; 3],
    t: [f64; 3],
}

impl Affine {
    const IDENTITY: Affine = Affine {
        r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        t: [0.0; 3],
    };
    fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|i| (0..3).map(|j| self.r[i][j] * p[j]).sum::<f64>() + self.t[i])
    }
    /// `self` after `inner`.
    fn then_after(&self, inner: &Affine) -> Affine {
        let r = [0, 1, 2]
            .map(|i| [0, 1, 2].map(|j| (0..3).map(|k| self.r[i][k] * inner.r[k][j]).sum()));
        Affine {
            r,
            t: self.apply(inner.t),
        }
    }
}

/// Writes a random AC3D object with `depth` levels of random kids under `parent`,
/// appending the expected world-frame triangles and their object names.
fn write_ac_object(
    rng: &mut Rng,
    text: &mut String,
    parent: Affine,
    depth: usize,
    want: &mut Vec<([[f64; 3]; 3], String)>,
    next_name: &mut usize,
) {
    let local = Affine {
        r: random_rotation(rng),
        t: [(); 3].map(|_| rng.next_f64() * 4.0 - 2.0),
    };
    let world = parent.then_after(&local);
    let name = format!("part{next_name}");
    *next_name += 1;
    let (points, faces) = random_mesh(rng, 6, 4);
    let points: Vec<[f64; 3]> = points
        .iter()
        .map(|p| p.map(|x| f64::from(x as f32)))
        .collect();
    *text += &format!("OBJECT poly\nname \"{name}\"\n");
    let r = &local.r;
    *text += &format!(
        "rot {} {} {} {} {} {} {} {} {}\nloc {} {} {}\n",
        r[0][0] as f32,
        r[0][1] as f32,
        r[0][2] as f32,
        r[1][0] as f32,
        r[1][1] as f32,
        r[1][2] as f32,
        r[2][0] as f32,
        r[2][1] as f32,
        r[2][2] as f32,
        local.t[0] as f32,
        local.t[1] as f32,
        local.t[2] as f32
    );
    *text += &format!("numvert {}\n", points.len());
    for p in &points {
        *text += &format!("{} {} {}\n", p[0] as f32, p[1] as f32, p[2] as f32);
    }
    // The faces as polygons, then the first two again as one 4-vertex strip.
    let strip = [faces[0][0], faces[0][1], faces[0][2], faces[1][0]];
    let strip_ok = strip[3] != strip[1] && strip[3] != strip[2];
    *text += &format!("numsurf {}\n", faces.len() + 2);
    for f in &faces {
        *text += &format!(
            "SURF 0x20\nmat 0\nrefs 3\n{} 0 0\n{} 0 0\n{} 0 0\n",
            f[0], f[1], f[2]
        );
        want.push((f.map(|i| world.apply(points[i as usize])), name.clone()));
    }
    *text += &format!(
        "SURF 0x14\nmat 0\nrefs 4\n{} 0 0\n{} 0 0\n{} 0 0\n{} 0 0\n",
        strip[0], strip[1], strip[2], strip[3]
    );
    want.push((
        [strip[0], strip[1], strip[2]].map(|i| world.apply(points[i as usize])),
        name.clone(),
    ));
    if strip_ok {
        // The second triangle of a strip keeps the winding: (s2, s1, s3).
        want.push((
            [strip[2], strip[1], strip[3]].map(|i| world.apply(points[i as usize])),
            name.clone(),
        ));
    }
    // A line, which is not a face.
    *text += "SURF 0x02\nmat 0\nrefs 2\n0 0 0\n1 0 0\n";
    let kids = if depth == 0 {
        0
    } else {
        1 + rng.below(2) as usize
    };
    *text += &format!("kids {kids}\n");
    for _ in 0..kids {
        write_ac_object(rng, text, world, depth - 1, want, next_name);
    }
}

#[test]
fn ac3d_hierarchies_compose_rot_and_loc_from_the_leaves_up() {
    let mut rng = Rng::new(3);
    for _ in 0..5 {
        let mut text = String::from(
            "AC3Db\nMATERIAL \"x\" rgb 1 1 1  amb 0 0 0  emis 0 0 0  spec 0 0 0  shi 0  trans 0\nOBJECT world\nname \"world\"\n",
        );
        let mut want = Vec::new();
        let mut names = 0;
        text += "kids 2\n";
        for _ in 0..2 {
            write_ac_object(
                &mut rng,
                &mut text,
                Affine::IDENTITY,
                3,
                &mut want,
                &mut names,
            );
        }
        let file = ac3d::parse_ac3d(text.as_bytes()).unwrap();
        let tris: Vec<[[f64; 3]; 3]> = want.iter().map(|(t, _)| *t).collect();
        // Rotations written as f32 text: the tolerance covers their rounding through 4 levels.
        assert_triangles_close(&triangles(&file), &tris, 2e-5);
        for (f, (_, name)) in want.iter().enumerate() {
            assert_eq!(&file.groups[file.face_groups[f] as usize], name, "face {f}");
        }
    }
}

#[test]
fn ac3d_errors_name_the_line() {
    let head = "AC3Db\nOBJECT world\nkids 1\nOBJECT poly\nnumvert 3\n0 0 0\n1 0 0\n0 1 0\nnumsurf 1\nSURF 0x10\nmat 0\nrefs 3\n0 0 0\n1 0 0\n";
    let e = ac3d::parse_ac3d(format!("{head}9 0 0\nkids 0\n").as_bytes())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 15") && e.contains("9 is out of range"),
        "{e}"
    );
    let e = ac3d::parse_ac3d(format!("{head}2 0 0\n").as_bytes())
        .unwrap_err()
        .to_string();
    assert!(e.contains("no `kids` line"), "{e}");
    // Blank lines inside a reference list are skipped, as token-reading readers do.
    let blank = format!(
        "{}\n2 0 0\nkids 0\n",
        head.replace("0 0 0\n1 0 0\n", "0 0 0\n\n1 0 0\n")
    );
    assert_eq!(
        ac3d::parse_ac3d(blank.as_bytes()).unwrap().mesh.faces.len(),
        1
    );
    // Fewer kids than declared: what is there is read, with a warning naming the line.
    let short = format!("{}2 0 0\nkids 0\n", head.replace("kids 1", "kids 3"));
    let file = ac3d::parse_ac3d(short.as_bytes()).unwrap();
    assert_eq!(file.mesh.faces.len(), 1);
    assert_eq!(file.warnings.len(), 1);
    let w = &file.warnings[0];
    assert!(w.contains("2 kids short") && w.contains("line 3"), "{w}");
    let e = ac3d::parse_ac3d(b"not ac\n").unwrap_err().to_string();
    assert!(e.contains("AC3D"), "{e}");
}

/// A GLB holding one triangle mesh (the positions and u32 indices given) under a chain
/// of nodes with the given local column-major matrices, primitive `mode`.
fn glb(points: &[[f32; 3]], indices: &[u32], matrices: &[[f32; 16]], mode: u32) -> Vec<u8> {
    let mut bin = Vec::new();
    for p in points {
        for x in p {
            bin.extend_from_slice(&x.to_le_bytes());
        }
    }
    let index_offset = bin.len();
    for i in indices {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    let nodes: Vec<String> = matrices
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let m: Vec<String> = m.iter().map(|x| format!("{x:e}")).collect();
            let tail = if k + 1 < matrices.len() {
                format!(r#","children":[{}]"#, k + 1)
            } else {
                r#","mesh":0"#.to_owned()
            };
            format!(r#"{{"name":"n{k}","matrix":[{}]{tail}}}"#, m.join(","))
        })
        .collect();
    // glTF requires a position accessor's bounds.
    let (lo, hi) = points
        .iter()
        .fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), p| {
            (
                [0, 1, 2].map(|i| lo[i].min(p[i])),
                [0, 1, 2].map(|i| hi[i].max(p[i])),
            )
        });
    let bounds = format!(r#""min":{lo:?},"max":{hi:?}"#);
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1,"mode":{mode}}}]}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":{},"type":"VEC3",{bounds}}},
                     {{"bufferView":1,"componentType":5125,"count":{},"type":"SCALAR"}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":{index_offset}}},
                       {{"buffer":0,"byteOffset":{index_offset},"byteLength":{}}}],
        "buffers":[{{"byteLength":{}}}]}}"#,
        nodes.join(","),
        points.len(),
        indices.len(),
        4 * indices.len(),
        bin.len()
    );
    let mut json = json.into_bytes();
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    let mut out = b"glTF".to_vec();
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((28 + json.len() + bin.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}

#[test]
fn gltf_node_chains_apply_their_world_transforms_and_keep_the_winding_when_mirrored() {
    let mut rng = Rng::new(4);
    for trial in 0..6 {
        let (points, faces) = random_mesh(&mut rng, 20, 15);
        let points: Vec<[f32; 3]> = points.iter().map(|p| p.map(|x| x as f32)).collect();
        let indices: Vec<u32> = faces.iter().flatten().copied().collect();
        // 1 to 3 nodes; trial 1, 3, 5 mirror one axis somewhere in the chain.
        let mut world = Affine::IDENTITY;
        let mut matrices = Vec::new();
        let mut determinant = 1.0;
        for level in 0..=(trial % 3) {
            let mut local = Affine {
                r: random_rotation(&mut rng),
                t: [(); 3].map(|_| rng.next_f64() * 6.0 - 3.0),
            };
            let s = 0.5 + rng.next_f64();
            let mirror = if trial % 2 == 1 && level == 0 {
                -1.0
            } else {
                1.0
            };
            determinant *= mirror;
            for i in 0..3 {
                local.r[i][0] *= s * mirror;
                local.r[i][1] *= s;
                local.r[i][2] *= s;
            }
            let mut m = [0.0f32; 16];
            for c in 0..3 {
                for r in 0..3 {
                    m[4 * c + r] = local.r[r][c] as f32;
                }
                m[12 + c] = local.t[c] as f32;
            }
            m[15] = 1.0;
            // What the file holds is f32: compose those values.
            for c in 0..3 {
                for r in 0..3 {
                    local.r[r][c] = f64::from(m[4 * c + r]);
                }
                local.t[c] = f64::from(m[12 + c]);
            }
            world = world.then_after(&local);
            matrices.push(m);
        }
        let moved: Vec<[f64; 3]> = points
            .iter()
            .map(|p| world.apply(p.map(f64::from)))
            .collect();
        let want: Vec<[[f64; 3]; 3]> = faces
            .iter()
            .map(|f| {
                let f = if determinant < 0.0 {
                    [f[0], f[2], f[1]]
                } else {
                    *f
                };
                f.map(|i| moved[i as usize])
            })
            .collect();
        let file = gltf::parse_gltf(&glb(&points, &indices, &matrices, 4), None).unwrap();
        assert_triangles_close(&triangles(&file), &want, 1e-5);
        assert_eq!(file.groups, vec![format!("n{}", matrices.len() - 1)]);
    }
}

#[test]
fn gltf_strips_and_fans_become_their_triangles() {
    let points: Vec<[f32; 3]> = (0..6).map(|i| [i as f32, (i * i) as f32, 1.0]).collect();
    let id = [
        1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ];
    let strip = gltf::parse_gltf(&glb(&points, &[0, 1, 2, 3, 4], &[id], 5), None).unwrap();
    assert_eq!(strip.mesh.faces, vec![[0, 1, 2], [2, 1, 3], [2, 3, 4]]);
    let fan = gltf::parse_gltf(&glb(&points, &[0, 1, 2, 3, 4], &[id], 6), None).unwrap();
    assert_eq!(fan.mesh.faces, vec![[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
    // An index past the vertices is refused with the primitive named.
    let e = gltf::parse_gltf(&glb(&points, &[0, 1, 9], &[id], 4), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("mesh 0 primitive 0") && e.contains("index 9"),
        "{e}"
    );
}

#[test]
fn gltf_external_buffers_are_read_beside_the_file_and_must_stay_inside_its_folder() {
    let dir = std::env::temp_dir().join(format!("godeform-gltf-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    let mut bin = Vec::new();
    for x in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        bin.extend_from_slice(&x.to_le_bytes());
    }
    std::fs::write(dir.join("sub/tri angle.bin"), &bin).unwrap();
    std::fs::write(dir.join("outside.bin"), &bin).unwrap();
    let doc = |uri: &str| {
        format!(
            r#"{{"asset":{{"version":"2.0"}},"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],
            "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}}],
            "bufferViews":[{{"buffer":0,"byteLength":36}}],"buffers":[{{"byteLength":36,"uri":"{uri}"}}]}}"#
        )
    };
    let model = dir.join("sub/model.gltf");
    std::fs::write(&model, doc("tri%20angle.bin")).unwrap();
    // No nodes: every mesh once.
    let file = read_mesh_file(&model).unwrap();
    assert_eq!(file.mesh.faces, vec![[0, 1, 2]]);
    for uri in ["../outside.bin", "/etc/passwd"] {
        std::fs::write(&model, doc(uri)).unwrap();
        let e = read_mesh_file(&model).unwrap_err().to_string();
        assert!(
            e.contains("model.gltf") && e.contains("buffer 0"),
            "{uri}: {e}"
        );
    }
    std::fs::write(&model, doc("missing.bin")).unwrap();
    let e = read_mesh_file(&model).unwrap_err().to_string();
    assert!(e.contains("missing.bin"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn mesh_files_by_extension_refuse_folders_and_unknown_extensions() {
    let dir = std::env::temp_dir().join(format!("godeform-mesh-ext-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("folder.stl")).unwrap();
    let e = read_mesh_file(dir.join("folder.stl"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("folder.stl") && e.contains("not a regular file"),
        "{e}"
    );
    std::fs::write(dir.join("x.fbx"), b"").unwrap();
    let e = read_mesh_file(dir.join("x.fbx")).unwrap_err().to_string();
    assert!(
        e.contains("fbx") && e.contains(".glb") && e.contains(".ac"),
        "{e}"
    );
    // The extension is read in any case.
    std::fs::write(
        dir.join("T.OFF"),
        b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
    )
    .unwrap();
    assert_eq!(
        read_mesh_file(dir.join("T.OFF")).unwrap().mesh.faces.len(),
        1
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn ac3d_reads_old_mac_line_endings_and_keeps_only_the_finest_level_of_detail() {
    let object = |name: &str, x: f32| {
        format!(
            "OBJECT group\nname \"{name}\"\nkids 1\nOBJECT poly\nnumvert 3\n{x} 0 0\n1 0 0\n0 1 0\nnumsurf 1\nSURF 0x10\nmat 0\nrefs 3\n0 0 0\n1 0 0\n2 0 0\nkids 0\n"
        )
    };
    let text = format!(
        "AC3Db\nOBJECT world\nkids 3\n{}{}{}",
        object("LOD 0/800", 0.0),
        object("LOD 800/1800", 5.0),
        object("wing", -1.0)
    );
    let unix = ac3d::parse_ac3d(text.as_bytes()).unwrap();
    assert_eq!(
        unix.mesh.faces.len(),
        2,
        "the LOD 800/1800 copy is left out"
    );
    assert!(unix.mesh.positions().iter().all(|p| p.x != 5.0));
    for ending in ["\r", "\r\n"] {
        let other = ac3d::parse_ac3d(text.replace('\n', ending).as_bytes()).unwrap();
        assert_eq!(other, unix, "{ending:?}");
    }
    // Line numbers count lone CRs as line ends.
    let e = ac3d::parse_ac3d(b"AC3Db\rOBJECT poly\rnumvert 1\rx 0 0\rkids 0\r")
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 4"), "{e}");
}

/// The mesh writers: every output format read back by this crate's readers (trimesh
/// reads the same files in tests/python/test_mesh_output.py): the same vertices in
/// order, faces and, where the format keeps them, colours.
#[test]
fn written_meshes_read_back_with_their_faces_and_colours() {
    let mut rng = Rng::new(5);
    let (points, faces) = random_mesh(&mut rng, 60, 100);
    let mut mesh = godeform_core::TriMesh::new(
        points
            .iter()
            .map(|p| godeform_core::Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
            .collect(),
        faces.clone(),
    );
    mesh.vertices.colors = Some(
        (0..60)
            .map(|_| [(); 3].map(|_| rng.below(256) as u8))
            .collect(),
    );
    let dir = std::env::temp_dir().join(format!("godeform-mesh-out-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for ext in godeform_core::io::MESH_OUTPUT_EXTENSIONS {
        let path = dir.join(format!("m.{ext}"));
        godeform_core::io::write_mesh(&path, &mesh).unwrap();
        let back = read_mesh_file(&path).unwrap().mesh;
        assert_eq!(back.positions(), mesh.positions(), "{ext}");
        assert_eq!(back.faces, faces, "{ext}");
        if ext != "glb" {
            assert_eq!(back.vertices.colors, mesh.vertices.colors, "{ext}");
        }
    }
    let err = godeform_core::io::write_mesh(dir.join("m.stl"), &mesh).unwrap_err();
    assert!(
        err.to_string().contains("expected .ply, .obj, .glb"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
