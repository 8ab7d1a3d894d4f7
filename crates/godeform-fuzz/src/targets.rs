//! The fuzz targets: one per file format godeform reads. A target's run parses the
//! bytes with the library's own reader and, when they are accepted, checks what a
//! caller relies on (sizes agree, indices in range, a written copy reads back the same);
//! a broken promise is an `Err`, which the supervisor records like a panic.

use std::io::Cursor;

use godeform_core::io::{
    ac3d, camera_json, frames, gltf, grasp_json, image, npy, obj, off, ply, stl,
};
use godeform_core::render::Image;

/// A target's verdict on one input: `Err` says which promise an accepted input broke.
pub type Broken = Result<(), String>;

/// One file format under test.
pub struct Target {
    /// Its name on the command line.
    pub name: &'static str,
    /// What it reads, for `--list`.
    pub about: &'static str,
    /// Words of the format that a mutation may insert.
    pub tokens: &'static [&'static str],
    /// Valid files to start from (built by the library's writers, or by hand for
    /// variants the writers do not make).
    pub seeds: fn() -> anyhow::Result<Vec<Vec<u8>>>,
    /// Reads one input: `Err` (what broke) when an accepted input breaks a promise.
    pub run: fn(&[u8]) -> Broken,
}

/// Every target, in the order a full run takes them.
pub fn all() -> Vec<Target> {
    vec![
        Target {
            name: "ply",
            about: "PLY meshes and clouds (ASCII, binary in both byte orders): core::io::ply",
            tokens: &[
                "element vertex ",
                "element face ",
                "property float x\n",
                "property list uchar int vertex_indices\n",
                "property list uint uint vertex_indices\n",
                "property double nx\n",
                "property uchar red\n",
                "format binary_big_endian 1.0\n",
                "format ascii 1.0\n",
                "end_header\n",
                "comment x\n",
                "\n",
                " ",
            ],
            seeds: seeds::ply,
            run: run::ply,
        },
        Target {
            name: "obj",
            about: "Wavefront OBJ meshes: core::io::obj",
            tokens: &[
                "v ", "vn ", "vt ", "f ", "/", "//", "-", "\n", " ", "\u{feff}", "o x\n", "\\\n",
            ],
            seeds: seeds::obj,
            run: run::obj,
        },
        Target {
            name: "stl",
            about: "STL meshes (binary and ASCII): core::io::stl",
            tokens: &[
                "solid x\n",
                "facet normal 0 0 1\n",
                "outer loop\n",
                "vertex 0 1 0\n",
                "endloop\n",
                "endfacet\n",
                "endsolid\n",
                "\u{0}\u{0}\u{0}\u{0}",
                "\u{ff}\u{ff}\u{ff}\u{7f}",
            ],
            seeds: seeds::stl,
            run: run::stl,
        },
        Target {
            name: "off",
            about: "OFF meshes (OFF, COFF, NOFF; ModelNet's joined header): core::io::off",
            tokens: &[
                "OFF\n",
                "COFF",
                "4 ",
                "3 0 1 2\n",
                "# c\n",
                "\n",
                " ",
                "-1",
                "99999999999",
            ],
            seeds: seeds::off,
            run: run::off,
        },
        Target {
            name: "ac3d",
            about: "AC3D meshes (object hierarchy with rot/loc, polygons, strips): core::io::ac3d",
            tokens: &[
                "OBJECT poly\n",
                "kids 1\n",
                "kids 0\n",
                "numvert 3\n",
                "numsurf 1\n",
                "SURF 0x14\n",
                "SURF 0x10\n",
                "mat 0\n",
                "refs 3\n",
                "0 0 0\n",
                "rot 0 1 0 -1 0 0 0 0 1\n",
                "loc 1 2 3\n",
                "name \"wing\"\n",
                "data 4\n",
                "\n",
            ],
            seeds: seeds::ac3d,
            run: run::ac3d,
        },
        Target {
            name: "gltf",
            about: "glTF 2.0 meshes (.glb and .gltf with data URIs; node transforms, strips, fans): core::io::gltf",
            tokens: &[
                "\"mode\":5",
                "\"mode\":6",
                "\"children\":[0]",
                "\"count\":",
                "\"byteStride\":",
                "\"matrix\":[",
                "\"scale\":[-1,1,1]",
                "\"byteOffset\":",
                "9",
                ",",
                "]",
                "}",
            ],
            seeds: seeds::gltf,
            run: run::gltf,
        },
        Target {
            name: "npy",
            about: "NPY arrays (u1, i4, i8, u4, f4, f8): core::io::npy",
            tokens: &[
                "'descr': '<f8'",
                "'fortran_order': True",
                "'shape': (",
                ")",
                ",",
                "(",
                "'>f4'",
                "'|u1'",
                "}",
            ],
            seeds: seeds::npy,
            run: run::npy,
        },
        Target {
            name: "png",
            about: "PNG images as RGB, mask and depth: core::io::image",
            tokens: &["IHDR", "IDAT", "IEND", "PLTE", "tRNS", "acTL", "fcTL"],
            seeds: seeds::png,
            run: run::image,
        },
        Target {
            name: "webp-tiff-bmp",
            about: "WebP (lossless), TIFF and BMP images, with and without alpha, as RGB and mask: core::io::image",
            tokens: &[
                "RIFF", "WEBP", "VP8L", "VP8X", "EXIF", "II*\u{0}", "MM\u{0}*", "BM",
            ],
            seeds: seeds::webp_tiff_bmp,
            run: run::image,
        },
        Target {
            name: "jpeg",
            about: "JPEG images (baseline, progressive, grey, EXIF orientation) as RGB and mask: core::io::image",
            tokens: &[
                "\u{ff}\u{c0}",
                "\u{ff}\u{c2}",
                "\u{ff}\u{da}",
                "\u{ff}\u{dd}",
                "\u{ff}\u{e1}Exif",
                "\u{ff}\u{d9}",
            ],
            seeds: seeds::jpeg,
            run: run::image,
        },
        Target {
            name: "safetensors",
            about: "network weights (F32, F64, F16, BF16): model::weights",
            tokens: &[
                "\"dtype\":\"F16\"",
                "\"shape\":[",
                "\"data_offsets\":[",
                "\"__metadata__\":{",
                "]",
                ",",
                "9",
            ],
            seeds: seeds::safetensors,
            run: run::safetensors,
        },
        Target {
            name: "onnx",
            about: "salient-object networks (ONNX): model::onnx and model::salient (opened and, when small, run)",
            tokens: &[
                "Conv",
                "Resize",
                "MaxPool",
                "Concat",
                "linear",
                "half_pixel",
                "\x08\x01",
                "\x12\x00",
                "\x7f\x7f",
            ],
            seeds: seeds::onnx,
            run: run::onnx,
        },
        Target {
            name: "config",
            about: "network configs (JSON): model::config",
            tokens: &[
                "{", "}", "[", "]", ",", ":", "null", "true", "\"", "-1", "1e400",
            ],
            seeds: seeds::config,
            run: run::config,
        },
        Target {
            name: "mcap",
            about: "robot recordings (MCAP) and their camera frames (ROS 2 CDR, Foxglove JSON): core::io::mcap and frames",
            tokens: &[
                "\u{89}MCAP0\r\n",
                "sensor_msgs/msg/Image",
                "rgb8",
                "mono8",
                "\"width\":",
                "\"data\":\"",
            ],
            seeds: seeds::mcap,
            run: run::mcap,
        },
        Target {
            name: "manifest",
            about: "dataset manifests (JSON): core::data::dataset::parse_manifest",
            tokens: &[
                "{",
                "}",
                "[",
                "]",
                ",",
                "\"../\"",
                "\"/\"",
                "null",
                "\"version\":",
                "-1",
            ],
            seeds: seeds::manifest,
            run: run::manifest,
        },
        Target {
            name: "camera",
            about: "camera JSON (intrinsics and pose): core::io::camera_json",
            tokens: &[
                "{", "}", "[", "]", ",", "null", "0", "-1", "1e39", "\"fx\":",
            ],
            seeds: seeds::camera,
            run: run::camera,
        },
        Target {
            name: "grasp",
            about: "grasp JSON (contacts, friction): core::io::grasp_json",
            tokens: &[
                "{",
                "}",
                "[",
                "]",
                ",",
                "null",
                "0",
                "-1",
                "1e39",
                "\"normal\":",
            ],
            seeds: seeds::grasp,
            run: run::grasp,
        },
        Target {
            name: "mjcf",
            about: "MJCF hands (classes, orientations, joints, geoms, sites, fixed tendons): core::hand::mjcf",
            tokens: &[
                "<body>",
                "</body>",
                "<joint/>",
                "<geom size=\"0.01\"/>",
                " type=\"slide\"",
                " class=\"c\"",
                " childclass=\"c\"",
                " range=\"-1 1\"",
                " euler=\"1 2 3\"",
                " fromto=\"0 0 0 0 0 1\"",
                " quat=\"0 0 0 0\"",
                "<default class=\"d\">",
                "</default>",
                "<include file=\"seed.xml\"/>",
                "1e6",
                "-",
                "\"",
            ],
            seeds: seeds::mjcf,
            run: run::mjcf,
        },
    ]
}

/// A target for testing the supervisor, not a reader: by its input's length it panics,
/// aborts, allocates beyond any memory limit, or hangs, and otherwise returns.
pub fn canary() -> Target {
    Target {
        name: "canary",
        about: "the supervisor's own test: panics, aborts, exhausts memory and hangs on purpose",
        tokens: &["x"],
        seeds: || Ok(vec![vec![0; 100], vec![1; 37], b"canary".to_vec()]),
        run: |data| match data.len() {
            // A reader that panics is what the supervisor exists to catch: this one does
            // on purpose, in a target no run takes unless named.
            n if n % 13 == 3 => panic!("canary: a panic"),
            n if n % 29 == 5 => std::process::abort(),
            n if n % 31 == 7 => {
                let v = vec![1u8; 1 << 40];
                std::hint::black_box(v);
                Ok(())
            }
            n if n % 37 == 11 => loop {
                std::thread::sleep(std::time::Duration::from_secs(1));
            },
            _ => Ok(()),
        },
    }
}

/// The target called `name` (the readers' targets, and [`canary`]).
pub fn find(name: &str) -> anyhow::Result<Target> {
    all()
        .into_iter()
        .chain([canary()])
        .find(|t| t.name == name)
        .ok_or_else(|| {
            let names: Vec<_> = all().iter().map(|t| t.name).collect();
            anyhow::anyhow!("no fuzz target {name:?} (targets: {})", names.join(", "))
        })
}

/// The runs: each reads its input, and checks what an accepted input promises.
mod run {
    use super::*;

    /// `Err(what)` unless `ok`.
    fn promise(ok: bool, what: impl FnOnce() -> String) -> Broken {
        if ok { Ok(()) } else { Err(what()) }
    }

    fn check_image<T>(what: &str, im: &Image<T>) -> Broken {
        let pixels = u64::from(im.width) * u64::from(im.height);
        promise(im.pixels.len() as u64 == pixels, || {
            format!("{what}: pixel count")
        })?;
        promise(pixels <= image::max_pixels(), || {
            format!("{what}: above the pixel limit")
        })
    }

    pub fn image(data: &[u8]) -> Broken {
        if let Ok(rgb) = image::decode_rgb(data) {
            check_image("RGB", &rgb)?;
        }
        if let Ok(mask) = image::decode_mask(data) {
            check_image("mask", &mask)?;
        }
        if let Ok(depth) = image::decode_depth(data) {
            check_image("depth", &depth)?;
            promise(
                depth.pixels.iter().all(|d| d.is_finite() && *d >= 0.0),
                || "depth: a negative or non-finite value".into(),
            )?;
        }
        Ok(())
    }

    /// Something written from an accepted value reads back as `same` says.
    fn reads_back<T, E: std::fmt::Display>(
        what: &str,
        again: Result<T, E>,
        same: impl FnOnce(&T) -> bool,
    ) -> Broken {
        match again {
            Ok(v) => promise(same(&v), || {
                format!("{what}: written and read back, it differs")
            }),
            Err(e) => Err(format!("{what}: written, it does not read back: {e}")),
        }
    }

    /// An accepted mesh validates, and its own binary PLY reads back with its sizes.
    fn check_mesh(mesh: &godeform_core::geometry::mesh::TriMesh) -> Broken {
        mesh.validate()
            .map_err(|e| format!("an accepted mesh does not validate: {e}"))?;
        match ply::encode_ply(mesh, ply::Encoding::BinaryLittleEndian) {
            Ok(bytes) => reads_back("mesh", ply::parse_ply(&bytes), |again| {
                again.vertices.len() == mesh.vertices.len() && again.faces == mesh.faces
            }),
            Err(_) => Ok(()),
        }
    }

    /// A mesh file's promises: the mesh validates and writes, one group per face, every
    /// group index in range.
    fn check_mesh_file(file: &godeform_core::io::MeshFile) -> Broken {
        if file.face_groups.len() != file.mesh.faces.len() {
            return Err(format!(
                "{} faces but {} face groups",
                file.mesh.faces.len(),
                file.face_groups.len()
            ));
        }
        if let Some(g) = file
            .face_groups
            .iter()
            .find(|&&g| g as usize >= file.groups.len())
        {
            return Err(format!("face group {g} of {}", file.groups.len()));
        }
        check_mesh(&file.mesh)
    }

    pub fn stl(data: &[u8]) -> Broken {
        stl::parse_stl(data).map_or(Ok(()), |f| check_mesh_file(&f))
    }

    pub fn off(data: &[u8]) -> Broken {
        off::parse_off(data).map_or(Ok(()), |f| check_mesh_file(&f))
    }

    pub fn ac3d(data: &[u8]) -> Broken {
        ac3d::parse_ac3d(data).map_or(Ok(()), |f| check_mesh_file(&f))
    }

    pub fn gltf(data: &[u8]) -> Broken {
        gltf::parse_gltf(data, None).map_or(Ok(()), |f| check_mesh_file(&f))
    }

    pub fn ply(data: &[u8]) -> Broken {
        match ply::parse_ply_checked(data) {
            Ok((mesh, _)) => check_mesh(&mesh),
            Err(_) => Ok(()),
        }
    }

    pub fn obj(data: &[u8]) -> Broken {
        match obj::parse_obj_file(data) {
            Ok(file) => check_mesh_file(&file),
            Err(_) => Ok(()),
        }
    }

    pub fn npy(data: &[u8]) -> Broken {
        let Ok(array) = npy::parse_npy(data) else {
            return Ok(());
        };
        let _ = array.to_points();
        let bytes = npy::encode_npy(&array)
            .map_err(|e| format!("an accepted array does not write: {e}"))?;
        reads_back("array", npy::parse_npy(&bytes), |again| {
            again.shape == array.shape
        })
    }

    pub fn safetensors(data: &[u8]) -> Broken {
        let Ok(mut weights) = godeform_model::weights::Weights::parse(data, "fuzz".into()) else {
            return Ok(());
        };
        let keys: Vec<String> = weights.unused().into_iter().map(str::to_owned).collect();
        for key in keys {
            let shape = weights
                .shape(&key)
                .ok_or_else(|| format!("tensor {key}: listed without a shape"))?;
            let values = weights
                .take(&key, &shape)
                .map_err(|e| format!("tensor {key}: not taken at its own shape: {e}"))?;
            let len = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
            promise(Some(values.len()) == len, || {
                format!("tensor {key}: values for its shape")
            })?;
        }
        Ok(())
    }

    pub fn onnx(data: &[u8]) -> Broken {
        use godeform_model::salient::SalientNet;
        let Ok(graph) = godeform_model::onnx::parse(data) else {
            return Ok(());
        };
        let Ok(net) =
            SalientNet::from_graph(&graph, "fuzz", std::sync::Arc::new(godeform_gpu::Cpu))
        else {
            return Ok(());
        };
        let s = net.size();
        if s <= 16 {
            // Runs or fails with an error; a result is one value per input pixel.
            if let Ok(out) = net.run(&vec![0.25; s * s * 3]) {
                promise(out.len() == s * s, || {
                    format!("{} outputs for a {s} x {s} input", out.len())
                })?;
            }
        }
        Ok(())
    }

    pub fn config(data: &[u8]) -> Broken {
        if let Ok(text) = std::str::from_utf8(data) {
            let _ = godeform_model::config::ModelConfig::from_json(text, "fuzz");
        }
        Ok(())
    }

    pub fn mcap(data: &[u8]) -> Broken {
        let Ok(messages) = godeform_core::io::mcap::read_bytes(data, |_| true) else {
            return Ok(());
        };
        for message in messages {
            let schema = message
                .channel
                .schema
                .as_ref()
                .map_or("", |s| s.name.as_str());
            if frames::supported(schema, &message.channel.message_encoding)
                && let Ok(frame) =
                    frames::decode(schema, &message.channel.message_encoding, &message.data)
            {
                check_image("frame", &frame.image)?;
            }
        }
        Ok(())
    }

    pub fn manifest(data: &[u8]) -> Broken {
        if let Ok(text) = std::str::from_utf8(data) {
            let _ = godeform_core::data::dataset::parse_manifest(text);
        }
        Ok(())
    }

    pub fn camera(data: &[u8]) -> Broken {
        let Some(camera) = std::str::from_utf8(data)
            .ok()
            .and_then(|t| camera_json::camera_from_json(t).ok())
        else {
            return Ok(());
        };
        let again =
            camera_json::camera_to_json(&camera).and_then(|t| camera_json::camera_from_json(&t));
        reads_back("camera", again, |c| {
            c.intrinsics.width == camera.intrinsics.width
        })
    }

    /// An accepted hand: its kinematics finite at the joints' clamped zeros, and its
    /// surface points, pad candidates and posed mesh made or refused without a panic,
    /// the points on real bodies and the mesh's faces on its vertices.
    pub fn mjcf(data: &[u8]) -> Broken {
        use godeform_core::hand::{Configuration, Frame, parse_hand};
        let Some(hand) = std::str::from_utf8(data)
            .ok()
            .and_then(|t| parse_hand(t, std::path::Path::new("fuzz.xml")).ok())
        else {
            return Ok(());
        };
        let q = hand.clamp(&vec![0.0; hand.joints.len()]);
        let k = hand
            .forward(&Configuration {
                root: Frame::IDENTITY,
                q,
            })
            .map_err(|e| format!("mjcf: an accepted hand has no kinematics: {e}"))?;
        promise(
            k.bodies
                .iter()
                .all(|f| f.translation.is_finite() && f.rotation.is_finite()),
            || "mjcf: a body frame is not finite".into(),
        )?;
        if let Ok(points) = hand.surface_points(0.01) {
            promise(
                points
                    .iter()
                    .all(|p| p.body < hand.bodies.len() && p.local.is_finite()),
                || "mjcf: a surface point off the hand".into(),
            )?;
        }
        let _ = hand.contact_candidates(0.01);
        let mesh = hand.posed_mesh(&k, 1.0);
        let n = mesh.vertices.len() as u32;
        promise(mesh.faces.iter().flatten().all(|&i| i < n), || {
            "mjcf: a posed-mesh face off its vertices".into()
        })
    }

    pub fn grasp(data: &[u8]) -> Broken {
        let Some(grasp) = std::str::from_utf8(data)
            .ok()
            .and_then(|t| grasp_json::grasp_from_json(t).ok())
        else {
            return Ok(());
        };
        let again = grasp_json::grasp_to_json(&grasp).and_then(|t| grasp_json::grasp_from_json(&t));
        reads_back("grasp", again, |g| g.contacts.len() == grasp.contacts.len())
    }
}

/// The seeds: small valid files of every variant a reader handles.
mod seeds {
    use std::collections::BTreeMap;

    use anyhow::Result;
    use base64::Engine;
    use godeform_core::Vec3;
    use godeform_core::geometry::mesh::TriMesh;

    use super::*;

    /// A unit cube: 8 vertices, 12 triangles.
    fn cube() -> TriMesh {
        let positions = (0..8)
            .map(|i| Vec3::new((i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32))
            .collect();
        let faces = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        TriMesh::new(positions, faces)
    }

    pub fn ply() -> Result<Vec<Vec<u8>>> {
        let mut out = Vec::new();
        let mut coloured = cube();
        coloured.vertices.normals = Some(
            coloured
                .vertices
                .positions
                .iter()
                .map(|p| (*p - 0.5).normalize())
                .collect(),
        );
        coloured.vertices.colors = Some((0..8).map(|i| [i as u8 * 30, 255 - i as u8, 7]).collect());
        let cloud = TriMesh::new(coloured.vertices.positions.clone(), Vec::new());
        for mesh in [&cube(), &coloured, &cloud] {
            for encoding in [
                ply::Encoding::Ascii,
                ply::Encoding::BinaryLittleEndian,
                ply::Encoding::BinaryBigEndian,
            ] {
                out.push(ply::encode_ply(mesh, encoding)?);
            }
        }
        // Types the writer does not use: doubles, a quad, uint lists, an extra element.
        out.push(
            b"ply\nformat ascii 1.0\ncomment by hand\nelement vertex 4\nproperty double x\n\
              property double y\nproperty double z\nproperty int label\nelement face 1\n\
              property list uint uint vertex_indices\nelement edge 1\nproperty int a\n\
              end_header\n0 0 0 1\n1 0 0 2\n1 1 0 3\n0 1 0 4\n4 0 1 2 3\n7\n"
                .to_vec(),
        );
        Ok(out)
    }

    pub fn obj() -> Result<Vec<Vec<u8>>> {
        Ok(vec![
            b"# cube corner\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 5\n".to_vec(),
            b"o quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
              vn 0 0 1\ng top\nusemtl m\ns off\nf 1/1/1 2/2/1 3/3/1 4/4/1\nf -4//1 -3//1 -2//1\n\
              l 1 2\nf 1 2\n"
                .to_vec(),
            b"\xef\xbb\xbfv 0 0 0 1.0\r\nv 1 0 0\r\nv 0 \\\n 1 0\r\nf 1/1 2/2 3/3\r\n".to_vec(),
        ])
    }

    /// Binary STL bytes of the cube's triangles, with `header` at the start.
    fn binary_stl(header: &[u8]) -> Vec<u8> {
        let cube = cube();
        let mut out = header.to_vec();
        out.resize(80, b' ');
        out.extend_from_slice(&(cube.faces.len() as u32).to_le_bytes());
        for f in 0..cube.faces.len() {
            out.extend_from_slice(&[0; 12]);
            for p in cube.corners(f) {
                for v in p.to_array() {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
            out.extend_from_slice(&[0, 0]);
        }
        out
    }

    pub fn stl() -> Result<Vec<Vec<u8>>> {
        Ok(vec![
            binary_stl(b"binary"),
            // Binary files whose header starts with `solid` exist.
            binary_stl(b"solid but binary"),
            b"solid tri\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n\
              endloop\nendfacet\nfacet normal 0 0 1\nouter loop\nvertex 1 0 0\nvertex 1 1 0\n\
              vertex 0 1 0\nendloop\nendfacet\nendsolid tri\nsolid second\nfacet normal 0 0 0\n\
              outer loop\nvertex 0 0 1\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid\n"
                .to_vec(),
        ])
    }

    pub fn off() -> Result<Vec<Vec<u8>>> {
        Ok(vec![
            b"OFF\n# a quad and a triangle\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n4 0 1 2 3\n3 0 1 4 255 0 0\n"
                .to_vec(),
            b"OFF4 1 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 3\n".to_vec(),
            b"COFF\n3 1 3\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n3 0 1 2\n".to_vec(),
        ])
    }

    pub fn ac3d() -> Result<Vec<Vec<u8>>> {
        Ok(vec![
            b"AC3Db\nMATERIAL \"m\" rgb 1 1 1  amb 0.2 0.2 0.2  emis 0 0 0  spec 0 0 0  shi 10  trans 0\n\
              OBJECT world\nkids 2\nOBJECT poly\nname \"wing\"\nloc 1 0 0\nrot 0 1 0 -1 0 0 0 0 1\n\
              numvert 4\n0 0 0\n1 0 0\n1 1 0\n0 1 0\nnumsurf 1\nSURF 0x10\nmat 0\nrefs 4\n0 0 0\n\
              1 1 0\n2 1 1\n3 0 1\nkids 1\nOBJECT poly\nname \"tip\"\ndata 5\nab\ncd\nloc 0 0 2\n\
              numvert 3\n0 0 0\n1 0 0\n0 1 0\nnumsurf 2\nSURF 0x14\nmat 0\nrefs 3\n0 0 0\n1 0 0\n\
              2 0 0\nSURF 0x02\nmat 0\nrefs 2\n0 0 0\n1 0 0\nkids 0\nOBJECT group\nname \"empty\"\n\
              kids 0\n"
                .to_vec(),
        ])
    }

    pub fn gltf() -> Result<Vec<Vec<u8>>> {
        use base64::Engine;
        let mut bin = Vec::new();
        for v in [
            0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0,
        ] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        for i in [0u16, 1, 2, 0, 2, 3] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        let json = |uri: &str| {
            format!(
                r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
                "nodes":[{{"name":"body","mesh":0,"translation":[1,2,3],"children":[1]}},
                         {{"name":"mirror","mesh":0,"scale":[-1,1,1],"rotation":[0,0.7071068,0,0.7071068]}}],
                "meshes":[{{"name":"m","primitives":[{{"attributes":{{"POSITION":0}},"indices":1}},
                                                     {{"attributes":{{"POSITION":0}},"mode":5}}]}}],
                "accessors":[{{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3","min":[0,0,0],"max":[1,1,1]}},
                             {{"bufferView":1,"componentType":5123,"count":6,"type":"SCALAR"}}],
                "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":48}},{{"buffer":0,"byteOffset":48,"byteLength":12}}],
                "buffers":[{{"byteLength":60{uri}}}]}}"#
            )
        };
        let data_uri = format!(
            r#","uri":"data:application/octet-stream;base64,{}""#,
            base64::engine::general_purpose::STANDARD.encode(&bin)
        );
        let gltf_text = json(&data_uri).into_bytes();
        // The same document as a GLB: header, JSON chunk, BIN chunk (each 4-byte aligned).
        let mut json_chunk = json("").into_bytes();
        while json_chunk.len() % 4 != 0 {
            json_chunk.push(b' ');
        }
        let total = 12 + 8 + json_chunk.len() + 8 + bin.len();
        let mut glb = b"glTF".to_vec();
        glb.extend_from_slice(&2u32.to_le_bytes());
        glb.extend_from_slice(&(total as u32).to_le_bytes());
        glb.extend_from_slice(&(json_chunk.len() as u32).to_le_bytes());
        glb.extend_from_slice(b"JSON");
        glb.extend_from_slice(&json_chunk);
        glb.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        glb.extend_from_slice(b"BIN\0");
        glb.extend_from_slice(&bin);
        Ok(vec![gltf_text, glb])
    }

    pub fn npy() -> Result<Vec<Vec<u8>>> {
        use npy::{NpyArray, NpyData};
        let arrays = [
            NpyArray::new(
                vec![4, 3],
                NpyData::F32((0..12).map(|i| i as f32 * 0.5).collect()),
            )?,
            NpyArray::new(
                vec![2, 3],
                NpyData::F64(vec![1.0, -2.0, 3.5, 0.0, 1e-3, 7.0]),
            )?,
            NpyArray::new(vec![5], NpyData::I64(vec![0, 1, -2, 3, 4]))?,
            NpyArray::new(vec![2, 2, 2], NpyData::U8(vec![0, 1, 2, 3, 4, 5, 6, 7]))?,
            NpyArray::new(vec![3], NpyData::I32(vec![-1, 0, 1]))?,
            NpyArray::new(vec![0, 3], NpyData::U32(Vec::new()))?,
        ];
        arrays.iter().map(|a| Ok(npy::encode_npy(a)?)).collect()
    }

    /// PNGs from the library's writers (RGB, mask, depth), written to a scratch folder.
    pub fn png() -> Result<Vec<Vec<u8>>> {
        let dir = scratch("png")?;
        let rgb = Image {
            width: 5,
            height: 3,
            pixels: (0..15)
                .map(|i| [i as u8 * 17, 200, 255 - i as u8])
                .collect(),
        };
        let mask = Image {
            width: 4,
            height: 4,
            pixels: (0..16).map(|i| i % 3 == 0).collect(),
        };
        let depth = Image {
            width: 3,
            height: 2,
            pixels: vec![0.0, 0.5, 1.25, 2.0, 6.0, 0.1],
        };
        image::write_rgb(dir.join("rgb.png"), &rgb)?;
        image::write_mask(dir.join("mask.png"), &mask)?;
        image::write_depth(dir.join("depth.png"), &depth)?;
        let mut out = Vec::new();
        for name in ["rgb.png", "mask.png", "depth.png"] {
            out.push(std::fs::read(dir.join(name))?);
        }
        std::fs::remove_dir_all(&dir)?;
        Ok(out)
    }

    /// A folder of its own for writers that take paths.
    fn scratch(what: &str) -> Result<std::path::PathBuf> {
        let dir = std::env::temp_dir().join(format!("godeform-fuzz-{what}-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        Ok(dir)
    }

    /// An EXIF APP1 payload (little-endian TIFF) holding only an orientation.
    fn exif_orientation(orientation: u16) -> Vec<u8> {
        let mut v = b"Exif\0\0II*\0".to_vec();
        v.extend_from_slice(&8u32.to_le_bytes());
        v.extend_from_slice(&1u16.to_le_bytes());
        v.extend_from_slice(&0x0112u16.to_le_bytes());
        v.extend_from_slice(&3u16.to_le_bytes());
        v.extend_from_slice(&1u32.to_le_bytes());
        v.extend_from_slice(&u32::from(orientation).to_le_bytes());
        v.extend_from_slice(&0u32.to_le_bytes());
        v
    }

    pub fn jpeg() -> Result<Vec<Vec<u8>>> {
        use jpeg_encoder::{ColorType, Encoder};
        let (w, h) = (9u16, 7u16);
        let rgb: Vec<u8> = (0..usize::from(w * h) * 3)
            .map(|i| (i * 37 % 251) as u8)
            .collect();
        let grey: Vec<u8> = rgb.iter().step_by(3).copied().collect();
        let mut out = Vec::new();
        for (progressive, exif, colour) in [
            (false, None, true),
            (true, None, true),
            (false, Some(6), true),
            (false, None, false),
        ] {
            let mut bytes = Vec::new();
            let mut encoder = Encoder::new(&mut bytes, 80);
            encoder.set_progressive(progressive);
            if let Some(o) = exif {
                encoder.add_app_segment(1, exif_orientation(o))?;
            }
            if colour {
                encoder.encode(&rgb, w, h, ColorType::Rgb)?;
            } else {
                encoder.encode(&grey, w, h, ColorType::Luma)?;
            }
            out.push(bytes);
        }
        Ok(out)
    }

    /// Small images in every format the `image` crate reads for godeform other than
    /// JPEG, RGB and RGBA.
    pub fn webp_tiff_bmp() -> Result<Vec<Vec<u8>>> {
        use ::image::{ExtendedColorType, ImageEncoder, codecs};
        let (w, h) = (9u32, 7u32);
        let rgba: Vec<u8> = (0..(w * h * 4) as usize)
            .map(|i| (i * 37 % 251) as u8)
            .collect();
        let rgb: Vec<u8> = rgba
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        let mut out = Vec::new();
        for (data, colour) in [
            (&rgb, ExtendedColorType::Rgb8),
            (&rgba, ExtendedColorType::Rgba8),
        ] {
            let mut webp = Vec::new();
            codecs::webp::WebPEncoder::new_lossless(&mut webp).write_image(data, w, h, colour)?;
            let mut tiff = std::io::Cursor::new(Vec::new());
            codecs::tiff::TiffEncoder::new(&mut tiff).write_image(data, w, h, colour)?;
            let mut bmp = Vec::new();
            codecs::bmp::BmpEncoder::new(&mut bmp).write_image(data, w, h, colour)?;
            out.extend([webp, tiff.into_inner(), bmp]);
        }
        Ok(out)
    }

    pub fn onnx() -> Result<Vec<Vec<u8>>> {
        let weights: Vec<f32> = (0..91).map(|i| (i as f32 * 0.37).sin()).collect();
        Ok(vec![godeform_model::onnx::sample_model(&weights)])
    }

    pub fn safetensors() -> Result<Vec<Vec<u8>>> {
        use safetensors::tensor::{Dtype, TensorView};
        let f32s: Vec<u8> = (0..6)
            .flat_map(|i| (i as f32 * 0.25).to_le_bytes())
            .collect();
        let f64s: Vec<u8> = (0..4)
            .flat_map(|i| (f64::from(i) - 1.5).to_le_bytes())
            .collect();
        let halves: Vec<u8> = [0x3c00u16, 0xc000, 0x7bff, 0x0001]
            .iter()
            .flat_map(|h| h.to_le_bytes())
            .collect();
        let tensors = vec![
            (
                "blocks.0.weight",
                TensorView::new(Dtype::F32, vec![2, 3], &f32s)?,
            ),
            (
                "blocks.0.bias",
                TensorView::new(Dtype::F64, vec![4], &f64s)?,
            ),
            (
                "norm.gain",
                TensorView::new(Dtype::F16, vec![2, 2], &halves)?,
            ),
            ("norm.bias", TensorView::new(Dtype::BF16, vec![4], &halves)?),
        ];
        let metadata: Option<std::collections::HashMap<String, String>> = Some(
            [("format".to_owned(), "pt".to_owned())]
                .into_iter()
                .collect(),
        );
        Ok(vec![
            safetensors::serialize(tensors.clone(), metadata)?,
            safetensors::serialize(tensors.into_iter().take(1), None)?,
        ])
    }

    pub fn config() -> Result<Vec<Vec<u8>>> {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/configs");
        ["tiny.json", "paper.json"]
            .iter()
            .map(|f| Ok(std::fs::read(root.join(f))?))
            .collect()
    }

    /// A recording with one channel of each camera-image schema godeform reads.
    pub fn mcap() -> Result<Vec<Vec<u8>>> {
        let (w, h) = (4u32, 3u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| i as u8 * 7).collect();
        let png = png()?.remove(0);
        /// A CDR `u32`, aligned to 4 bytes after the encapsulation header.
        fn put_u32(v: &mut Vec<u8>, x: u32) {
            while !(v.len() - 4).is_multiple_of(4) {
                v.push(0);
            }
            v.extend_from_slice(&x.to_le_bytes());
        }
        /// A CDR message's encapsulation and `std_msgs/Header` (stamp, frame "cam").
        fn header() -> Vec<u8> {
            let mut v = vec![0, 1, 0, 0];
            put_u32(&mut v, 12);
            put_u32(&mut v, 34);
            put_u32(&mut v, 4);
            v.extend_from_slice(b"cam\0");
            v
        }
        let mut cdr_image = header();
        put_u32(&mut cdr_image, h);
        put_u32(&mut cdr_image, w);
        put_u32(&mut cdr_image, 5);
        cdr_image.extend_from_slice(b"rgb8\0");
        cdr_image.push(0);
        put_u32(&mut cdr_image, w * 3);
        put_u32(&mut cdr_image, rgb.len() as u32);
        cdr_image.extend_from_slice(&rgb);
        let mut cdr_compressed = header();
        put_u32(&mut cdr_compressed, 4);
        cdr_compressed.extend_from_slice(b"png\0");
        put_u32(&mut cdr_compressed, png.len() as u32);
        cdr_compressed.extend_from_slice(&png);
        let b64 = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
        let raw_json = serde_json::json!({"width": w, "height": h, "step": w * 3, "encoding": "rgb8", "data": b64(&rgb)});
        let compressed_json = serde_json::json!({"format": "png", "data": b64(&png)});
        // Protobuf as Foxglove's SDKs write it: (field << 3 | wire type), then the value.
        let field = |v: &mut Vec<u8>, number: u8, bytes: &[u8]| {
            v.push(number << 3 | 2);
            let mut n = bytes.len();
            while n >= 0x80 {
                v.push((n as u8 & 0x7f) | 0x80);
                n >>= 7;
            }
            v.push(n as u8);
            v.extend_from_slice(bytes);
        };
        let mut raw_protobuf = Vec::new();
        for (number, value) in [(2u8, w), (3, h), (5, w * 3)] {
            raw_protobuf.push(number << 3 | 5);
            raw_protobuf.extend_from_slice(&value.to_le_bytes());
        }
        field(&mut raw_protobuf, 4, b"rgb8");
        field(&mut raw_protobuf, 6, &rgb);
        field(&mut raw_protobuf, 7, b"cam");
        let mut compressed_protobuf = Vec::new();
        field(&mut compressed_protobuf, 3, b"png");
        field(&mut compressed_protobuf, 2, &png);
        let messages: [(&str, &str, &str, Vec<u8>); 6] = [
            ("/ros/raw", "sensor_msgs/msg/Image", "cdr", cdr_image),
            (
                "/ros/compressed",
                "sensor_msgs/msg/CompressedImage",
                "cdr",
                cdr_compressed,
            ),
            (
                "/fox/raw",
                "foxglove.RawImage",
                "json",
                serde_json::to_vec(&raw_json)?,
            ),
            (
                "/fox/compressed",
                "foxglove.CompressedImage",
                "json",
                serde_json::to_vec(&compressed_json)?,
            ),
            ("/pb/raw", "foxglove.RawImage", "protobuf", raw_protobuf),
            (
                "/pb/compressed",
                "foxglove.CompressedImage",
                "protobuf",
                compressed_protobuf,
            ),
        ];
        let mut out = Vec::new();
        for compression in [
            None,
            Some(mcap::Compression::Zstd),
            Some(mcap::Compression::Lz4),
        ] {
            let mut writer = mcap::WriteOptions::new()
                .compression(compression)
                .create(Cursor::new(Vec::new()))?;
            for (n, (topic, schema, encoding, data)) in messages.iter().enumerate() {
                let schema_id = writer.add_schema(
                    schema,
                    match *encoding {
                        "cdr" => "ros2msg",
                        "protobuf" => "protobuf",
                        _ => "jsonschema",
                    },
                    b"",
                )?;
                let channel = writer.add_channel(schema_id, topic, encoding, &BTreeMap::new())?;
                let header = mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: n as u32,
                    log_time: 1000 * n as u64,
                    publish_time: 1000 * n as u64,
                };
                writer.write_to_known_channel(&header, data)?;
            }
            writer.finish()?;
            out.push(writer.into_inner().into_inner());
        }
        Ok(out)
    }

    pub fn manifest() -> Result<Vec<Vec<u8>>> {
        use godeform_core::data::dataset::{DatasetConfig, plan};
        let config = DatasetConfig {
            shapes_per_category: 3,
            templates: 1,
            ..DatasetConfig::default()
        };
        let manifest = plan(&config)?;
        Ok(vec![serde_json::to_vec_pretty(&manifest)?])
    }

    pub fn camera() -> Result<Vec<Vec<u8>>> {
        let rig = godeform_core::render::camera::template_rig(2, 64)?;
        let mut out: Vec<Vec<u8>> = rig
            .iter()
            .map(|c| Ok(camera_json::camera_to_json(c)?.into_bytes()))
            .collect::<Result<_>>()?;
        let example = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../assets/examples/mug/camera.json");
        out.push(std::fs::read(example)?);
        Ok(out)
    }

    /// Hands without mesh files: two fingers on a palm with every orientation form,
    /// classes, both joint kinds, every primitive geom, a site and a coupling tendon; and
    /// a one-link hand in degrees.
    pub fn mjcf() -> Result<Vec<Vec<u8>>> {
        let two_fingers = r#"<mujoco model="two">
  <compiler angle="radian" eulerseq="zyx"/>
  <default>
    <joint limited="true" range="0 1.5"/>
    <default class="finger"><geom type="capsule" size="0.008 0.02" contype="1"/></default>
  </default>
  <worldbody>
    <body name="palm" pos="0 0 0.1" quat="1 0 0 0">
      <geom type="box" size="0.04 0.01 0.05"/>
      <joint name="slide" type="slide" axis="0 0 1" range="-0.05 0.05"/>
      <body name="a" pos="0.02 0 0.05" euler="0.1 0.2 0.3" childclass="finger">
        <joint name="a1" axis="1 0 0" ref="0.1"/>
        <geom pos="0 0 0.02"/>
        <body name="a2" pos="0 0 0.04" axisangle="0 1 0 0.2">
          <joint name="a2" axis="1 0 0"/>
          <geom fromto="0 0 0 0 0 0.03" size="0.007"/>
          <site name="tip_a" pos="0 -0.007 0.03"/>
        </body>
      </body>
      <body name="b" pos="-0.02 0 0.05" xyaxes="1 0 0 0 0 1">
        <joint name="b1" axis="1 0 0" range="-1.5 0"/>
        <geom type="cylinder" size="0.008 0.02" pos="0 0 0.02"/>
        <body name="b2" pos="0 0 0.04" zaxis="0 0.1 1">
          <joint name="b2" axis="1 0 0" range="-1.5 0"/>
          <geom type="ellipsoid" size="0.008 0.006 0.015"/>
          <geom type="sphere" size="0.006" pos="0 0 0.015" contype="0" conaffinity="0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="couple" limited="true" range="-0.01 0.01">
      <joint joint="a1" coef="0.01"/>
      <joint joint="a2" coef="-0.01"/>
    </fixed>
  </tendon>
</mujoco>"#;
        let degrees = r#"<mujoco><worldbody><body name="b" euler="0 90 0">
  <joint name="j" range="0 90" limited="true"/><geom size="0.01"/>
</body></worldbody></mujoco>"#;
        Ok(vec![
            two_fingers.as_bytes().to_vec(),
            degrees.as_bytes().to_vec(),
        ])
    }

    pub fn grasp() -> Result<Vec<Vec<u8>>> {
        use godeform_core::grasp::{Contact, Grasp};
        let contact = |x: f32| Contact {
            position: Vec3::new(x, 0.0, 0.0),
            normal: Vec3::new(-x.signum(), 0.0, 0.0),
        };
        let grasps = [
            Grasp {
                contacts: vec![contact(0.5), contact(-0.5)],
                friction: 0.5,
                torque_scale: None,
            },
            Grasp {
                contacts: vec![contact(0.5), contact(-0.5), contact(0.25)],
                friction: 0.0,
                torque_scale: Some(0.3),
            },
        ];
        grasps
            .iter()
            .map(|g| Ok(grasp_json::grasp_to_json(g)?.into_bytes()))
            .collect()
    }
}
