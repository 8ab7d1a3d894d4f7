//! glTF 2.0 reading and writing. Reading (`.gltf` with its buffers, `.glb`) goes through the `gltf` crate's
//! document model: every mesh primitive of the default scene (or of every scene's root
//! nodes when none is named the default; or every mesh once when the file has no
//! nodes), moved by its node's world transform, as triangles (`TRIANGLES`,
//! `TRIANGLE_STRIP` and `TRIANGLE_FAN`; points and lines are skipped). A face's
//! sub-object is its node's name, or its mesh's when the node has none.
//!
//! Buffers come from the GLB's binary chunk, `data:` URIs (base64), or files next to
//! the `.gltf` named by relative URIs, which must stay inside its folder. Positions must
//! be `FLOAT` `VEC3` accessors (quantised positions, `KHR_mesh_quantization`, are refused),
//! indices unsigned scalars; sparse accessors are refused. glTF's units are metres and
//! its up axis is +y.
//!
//! Writing ([`encode_glb`]): one binary `.glb` of one node and one mesh primitive:
//! `POSITION` (`FLOAT` `VEC3` with its bounds), `COLOR_0` (`FLOAT` `VEC3`, linear 0..1,
//! the colours divided by 255) when the mesh has colours, and `UNSIGNED_INT` indices;
//! coordinates written as they are (no change of units or axes).

use std::path::Path;

use base64::Engine;
use glam::{Mat4, Vec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;

use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;
use crate::io::polygons::{MeshBuilder, MeshFile};

const FORMAT: &str = "glTF";

/// Nodes deeper than this below a scene's roots are refused (the node graph must be a
/// forest; this also stops a cyclic one).
const MAX_DEPTH: usize = 256;

/// The JSON part of a glTF file, not yet validated.
fn json_root(json: &[u8]) -> Result<gltf::json::Root> {
    gltf::json::deserialize::from_slice(json)
        .map_err(|e| Error::format(FORMAT, format!("invalid glTF JSON: {e}")))
}

/// Every primitive's `POSITION` accessor exists: `gltf` 1.4's validation indexes the
/// accessors by it unchecked (and panics on a file that names one past the end).
fn check_position_accessors(root: &gltf::json::Root) -> Result<()> {
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            let position =
                gltf::json::validation::Checked::Valid(gltf::json::mesh::Semantic::Positions);
            if let Some(index) = primitive.attributes.get(&position)
                && index.value() >= root.accessors.len()
            {
                return Err(Error::format(
                    FORMAT,
                    format!(
                        "meshes[{m}].primitives[{p}].attributes.POSITION: accessor {} of {}",
                        index.value(),
                        root.accessors.len()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// GLB chunk types and the container's magic and version.
const GLB_MAGIC: &[u8; 4] = b"glTF";
const GLB_JSON: &[u8; 4] = b"JSON";
const GLB_BIN: &[u8; 4] = b"BIN\0";

/// Encodes `mesh` as one binary glTF (`.glb`).
pub fn encode_glb(mesh: &TriMesh) -> Result<Vec<u8>> {
    mesh.validate()?;
    let n = mesh.vertices.len();
    if n == 0 || mesh.faces.is_empty() {
        return Err(Error::invalid(
            "mesh",
            "a glTF mesh needs vertices and faces",
        ));
    }
    let b = crate::geometry::frame::Aabb::of(mesh.positions())?;
    let mut bin: Vec<u8> = Vec::with_capacity(n * 24 + mesh.faces.len() * 12);
    let mut views = Vec::new();
    let mut view = |bin: &mut Vec<u8>, bytes: &[u8], target: u32| {
        let offset = bin.len();
        bin.extend_from_slice(bytes);
        views.push(serde_json::json!({
            "buffer": 0, "byteOffset": offset, "byteLength": bytes.len(), "target": target,
        }));
        views.len() - 1
    };
    const ARRAY_BUFFER: u32 = 34962;
    const ELEMENT_ARRAY_BUFFER: u32 = 34963;
    const FLOAT: u32 = 5126;
    const UNSIGNED_INT: u32 = 5125;
    let floats = |values: &mut dyn Iterator<Item = f32>| -> Vec<u8> {
        values.flat_map(f32::to_le_bytes).collect()
    };
    let positions = floats(&mut mesh.positions().iter().flat_map(|p| p.to_array()));
    let mut accessors = vec![serde_json::json!({
        "bufferView": view(&mut bin, &positions, ARRAY_BUFFER), "componentType": FLOAT,
        "count": n, "type": "VEC3", "min": b.min.to_array(), "max": b.max.to_array(),
    })];
    let mut attributes = serde_json::json!({"POSITION": 0});
    if let Some(colors) = &mesh.vertices.colors {
        let bytes = floats(&mut colors.iter().flat_map(|c| c.map(|x| f32::from(x) / 255.0)));
        attributes["COLOR_0"] = accessors.len().into();
        accessors.push(serde_json::json!({
            "bufferView": view(&mut bin, &bytes, ARRAY_BUFFER), "componentType": FLOAT,
            "count": n, "type": "VEC3",
        }));
    }
    let indices: Vec<u8> = mesh
        .faces
        .iter()
        .flatten()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    accessors.push(serde_json::json!({
        "bufferView": view(&mut bin, &indices, ELEMENT_ARRAY_BUFFER),
        "componentType": UNSIGNED_INT, "count": mesh.faces.len() * 3, "type": "SCALAR",
    }));
    let json = serde_json::json!({
        "asset": {"version": "2.0", "generator": "godeform"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "deformed"}],
        "meshes": [{"primitives": [{
            "attributes": attributes, "indices": accessors.len() - 1, "mode": 4,
        }]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bin.len()}],
    });
    let mut json = serde_json::to_vec(&json)
        .map_err(|e| Error::invalid("mesh", format!("cannot be encoded as glTF JSON: {e}")))?;
    // Chunks are padded to 4 bytes: JSON with spaces, the binary chunk with zeros.
    json.resize(json.len().next_multiple_of(4), b' ');
    bin.resize(bin.len().next_multiple_of(4), 0);
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let length = |x: usize| {
        u32::try_from(x).map_err(|_| Error::invalid("mesh", "is too large for one GLB file"))
    };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(GLB_MAGIC);
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&length(total)?.to_le_bytes());
    for (kind, chunk) in [(GLB_JSON, &json), (GLB_BIN, &bin)] {
        out.extend_from_slice(&length(chunk.len())?.to_le_bytes());
        out.extend_from_slice(kind);
        out.extend_from_slice(chunk);
    }
    Ok(out)
}

/// Parses a `.glb` or `.gltf` file's bytes. Buffers named by relative URIs are read
/// from `dir` (the file's folder); with `dir` `None` they are refused.
pub fn parse_gltf(data: &[u8], dir: Option<&Path>) -> Result<MeshFile> {
    let bad = |e: gltf::Error| Error::format(FORMAT, e.to_string());
    let (json, blob) = if data.starts_with(b"glTF") {
        let glb = gltf::binary::Glb::from_slice(data).map_err(bad)?;
        (json_root(&glb.json)?, glb.bin)
    } else {
        (json_root(data)?, None)
    };
    check_position_accessors(&json)?;
    let doc = &gltf::Document::from_json(json).map_err(bad)?;
    let buffers = doc
        .buffers()
        .map(|b| load_buffer(&b, blob.as_deref(), dir))
        .collect::<Result<Vec<_>>>()?;
    let mut builder = MeshBuilder::default();
    let roots: Vec<(gltf::Node, Mat4)> = match doc.default_scene() {
        Some(scene) => scene.nodes().map(|n| (n, Mat4::IDENTITY)).collect(),
        None => doc
            .scenes()
            .flat_map(|s| s.nodes())
            .map(|n| (n, Mat4::IDENTITY))
            .collect(),
    };
    if roots.is_empty() {
        for mesh in doc.meshes() {
            add_mesh(
                &mut builder,
                &mesh,
                mesh.name().unwrap_or(""),
                Mat4::IDENTITY,
                &buffers,
            )?;
        }
    }
    // Depth-first over the node forest, each node with its parent's world transform.
    let mut stack: Vec<(gltf::Node, Mat4, usize)> =
        roots.into_iter().rev().map(|(n, m)| (n, m, 0)).collect();
    while let Some((node, parent, depth)) = stack.pop() {
        if depth > MAX_DEPTH {
            return Err(Error::format(
                FORMAT,
                format!(
                    "node {} is more than {MAX_DEPTH} levels below its scene's root (a cycle?)",
                    node.index()
                ),
            ));
        }
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        if !world.is_finite() {
            return Err(Error::format(
                FORMAT,
                format!("node {}: its world transform is not finite", node.index()),
            ));
        }
        if let Some(mesh) = node.mesh() {
            let name = node.name().or(mesh.name()).unwrap_or("");
            add_mesh(&mut builder, &mesh, name, world, &buffers)?;
        }
        let children: Vec<_> = node.children().collect();
        stack.extend(children.into_iter().rev().map(|c| (c, world, depth + 1)));
    }
    builder.finish(FORMAT)
}

/// The bytes of one buffer, at least as long as it declares.
fn load_buffer(buffer: &gltf::Buffer, blob: Option<&[u8]>, dir: Option<&Path>) -> Result<Vec<u8>> {
    let what = format!("buffer {}", buffer.index());
    let bytes = match buffer.source() {
        gltf::buffer::Source::Bin => blob
            .ok_or_else(|| {
                Error::format(
                    FORMAT,
                    format!("{what} is the GLB binary chunk, which the file does not have"),
                )
            })?
            .to_vec(),
        gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
            let (_, payload) = uri.split_once(";base64,").ok_or_else(|| {
                Error::format(FORMAT, format!("{what}: a data URI that is not base64"))
            })?;
            base64::engine::general_purpose::STANDARD
                .decode(payload)
                .map_err(|e| Error::format(FORMAT, format!("{what}: its data URI: {e}")))?
        }
        gltf::buffer::Source::Uri(uri) => {
            let Some(dir) = dir else {
                return Err(Error::format(
                    FORMAT,
                    format!("{what} is the external file {uri:?}, which is not read here"),
                ));
            };
            let relative = percent_decode(uri).ok_or_else(|| {
                Error::format(FORMAT, format!("{what}: {uri:?} is not a valid URI"))
            })?;
            crate::paths::check_relative(&what, &relative)?;
            let path = dir.join(&relative);
            crate::paths::confine(dir, &path)?;
            super::read_bounded(&path, FORMAT)?
        }
    };
    if bytes.len() < buffer.length() {
        return Err(Error::format(
            FORMAT,
            format!(
                "{what} declares {} bytes but has {}",
                buffer.length(),
                bytes.len()
            ),
        ));
    }
    Ok(bytes)
}

/// `%XX` escapes decoded; `None` when one is malformed or the result is not UTF-8.
fn percent_decode(uri: &str) -> Option<String> {
    let bytes = uri.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = std::str::from_utf8(bytes.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// Adds every triangle primitive of `mesh`, its vertices moved by `world`.
fn add_mesh(
    builder: &mut MeshBuilder,
    mesh: &gltf::Mesh,
    name: &str,
    world: Mat4,
    buffers: &[Vec<u8>],
) -> Result<()> {
    builder.set_group(name);
    for primitive in mesh.primitives() {
        let what = format!("mesh {} primitive {}", mesh.index(), primitive.index());
        let err = |reason: String| Error::format(FORMAT, format!("{what}: {reason}"));
        if !matches!(
            primitive.mode(),
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        ) {
            continue;
        }
        let positions = primitive
            .get(&gltf::Semantic::Positions)
            .ok_or_else(|| err("it has no POSITION attribute".into()))?;
        check_accessor(&positions, buffers, &[DataType::F32], Dimensions::Vec3)
            .map_err(|r| err(format!("POSITION: {r}")))?;
        let indices = primitive.indices();
        if let Some(a) = &indices {
            check_accessor(
                a,
                buffers,
                &[DataType::U8, DataType::U16, DataType::U32],
                Dimensions::Scalar,
            )
            .map_err(|r| err(format!("indices: {r}")))?;
        }
        // (The crate's readers count from `count - 1`: an empty accessor is no geometry.)
        if positions.count() == 0 || indices.as_ref().is_some_and(|a| a.count() == 0) {
            continue;
        }
        let reader = primitive.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
        let first = builder.positions.len() as u32;
        let read = reader
            .read_positions()
            .ok_or_else(|| err("its POSITION data is out of its buffer".into()))?;
        for p in read {
            let p = world.transform_point3(Vec3::from_array(p));
            if !p.is_finite() {
                return Err(err(format!("a position is not finite: {p}")));
            }
            builder.positions.push(p);
        }
        let count = builder.positions.len() as u32 - first;
        let corners: Vec<u32> = match reader.read_indices() {
            Some(read) => read.into_u32().collect(),
            None if indices.is_some() => {
                return Err(err("its index data is out of its buffer".into()));
            }
            None => (0..count).collect(),
        };
        if let Some(&bad) = corners.iter().find(|&&i| i >= count) {
            return Err(err(format!(
                "index {bad} is out of range for its {count} vertices"
            )));
        }
        let corners: Vec<u32> = corners.into_iter().map(|i| first + i).collect();
        // A transform that mirrors (negative determinant) turns the winding; glTF says to
        // flip it back.
        builder.mirrored = world.determinant() < 0.0;
        match primitive.mode() {
            Mode::TriangleStrip => builder.add_strip(&corners),
            Mode::TriangleFan => builder.add_fan(&corners),
            _ => {
                for t in corners.chunks_exact(3) {
                    builder.add_polygon([t[0], t[1], t[2]]);
                }
            }
        }
        builder.mirrored = false;
    }
    Ok(())
}

/// Checks an accessor's type and that its elements lie inside its view and the view
/// inside its buffer; the reason when not.
fn check_accessor(
    accessor: &gltf::Accessor,
    buffers: &[Vec<u8>],
    types: &[DataType],
    dimensions: Dimensions,
) -> std::result::Result<(), String> {
    let index = accessor.index();
    if accessor.sparse().is_some() {
        return Err(format!("accessor {index} is sparse, which is not read"));
    }
    if !types.contains(&accessor.data_type()) || accessor.dimensions() != dimensions {
        return Err(format!(
            "accessor {index} holds {:?} {:?}; expected {types:?} {dimensions:?}",
            accessor.data_type(),
            accessor.dimensions()
        ));
    }
    let view = accessor
        .view()
        .ok_or_else(|| format!("accessor {index} has no buffer view"))?;
    let buffer = buffers
        .get(view.buffer().index())
        .ok_or_else(|| format!("buffer {} does not exist", view.buffer().index()))?;
    let view_end = view.offset().checked_add(view.length());
    if view_end.is_none_or(|end| end > buffer.len()) {
        return Err(format!(
            "buffer view {} (bytes {} + {}) is out of its buffer's {} bytes",
            view.index(),
            view.offset(),
            view.length(),
            buffer.len()
        ));
    }
    let size = accessor.size();
    let stride = view.stride().unwrap_or(size);
    let end = accessor.count().checked_sub(1).and_then(|last| {
        last.checked_mul(stride)?
            .checked_add(size)?
            .checked_add(accessor.offset())
    });
    match end {
        None if accessor.count() == 0 => Ok(()),
        Some(end) if end <= view.length() && stride >= size => Ok(()),
        _ => Err(format!(
            "accessor {index} ({} elements of {size} bytes, stride {stride}, from byte {}) is out of buffer view {}'s {} bytes",
            accessor.count(),
            accessor.offset(),
            view.index(),
            view.length()
        )),
    }
}
