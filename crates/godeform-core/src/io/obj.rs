//! Wavefront OBJ reading and writing. Reading: `v` positions (with optional per-vertex colours), `f` faces in
//! any of the `i`, `i/t`, `i//n`, `i/t/n` forms with positive or negative (relative)
//! indices, polygons split into fans of triangles, `o` and `g` names as the faces'
//! sub-objects. Texture coordinates, normals and materials are skipped. A UTF-8
//! byte-order mark is ignored; faces with fewer than 3 distinct vertices (`f 12 13`,
//! which some exporters write for edges) are skipped and counted, as trimesh and assimp
//! do. Writing ([`encode_obj`]): `v x y z` (with `r g b` in 0..1 after it when the mesh
//! has colours, the extension MeshLab, trimesh and Open3D read) and `f a b c`, 1-based.

use glam::Vec3;

use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;
use crate::io::polygons::{MeshBuilder, MeshFile, universal_lines};

const FORMAT: &str = "OBJ";

/// Encodes `mesh` as OBJ text: positions (and colours), then faces.
pub fn encode_obj(mesh: &TriMesh) -> Result<Vec<u8>> {
    use std::fmt::Write;
    mesh.validate()?;
    let mut out = String::with_capacity(mesh.vertices.len() * 40 + mesh.faces.len() * 24);
    out.push_str("# written by godeform\n");
    let colors = mesh.vertices.colors.as_deref();
    for (i, p) in mesh.positions().iter().enumerate() {
        let _ = write!(out, "v {} {} {}", p.x, p.y, p.z);
        if let Some(c) = colors {
            let [r, g, b] = c[i].map(|x| f32::from(x) / 255.0);
            let _ = write!(out, " {r:.6} {g:.6} {b:.6}");
        }
        out.push('\n');
    }
    for f in &mesh.faces {
        let _ = writeln!(out, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1);
    }
    Ok(out.into_bytes())
}

/// Parses OBJ text into a mesh.
pub fn parse_obj(data: &[u8]) -> Result<TriMesh> {
    Ok(parse_obj_file(data)?.mesh)
}

/// Parses OBJ text into a mesh with its faces' groups (the last `o` or `g` name before
/// each face) and the number of faces skipped.
pub fn parse_obj_file(data: &[u8]) -> Result<MeshFile> {
    let data = data.strip_prefix(b"\xef\xbb\xbf").unwrap_or(data);
    let text = String::from_utf8_lossy(data);
    let mut builder = MeshBuilder::default();
    let mut colors: Vec<[u8; 3]> = Vec::new();
    let mut corners = Vec::new();
    let mut lines = universal_lines(&text).enumerate();
    let mut joined = String::new();
    while let Some((line_no, first)) = lines.next() {
        let err = |reason: String| Error::format(FORMAT, format!("line {}: {reason}", line_no + 1));
        // A line ending in `\` continues on the next (errors name the first).
        let mut line = first;
        if first.trim_end().ends_with('\\') {
            joined.clear();
            let mut part = first;
            while let Some(head) = part.trim_end().strip_suffix('\\') {
                joined.push_str(head);
                joined.push(' ');
                match lines.next() {
                    Some((_, next)) => part = next,
                    None => {
                        part = "";
                        break;
                    }
                }
            }
            joined.push_str(part);
            line = &joined;
        }
        let line = line.split('#').next().unwrap_or("").trim();
        let mut words = line.split_ascii_whitespace();
        match words.next() {
            Some("v") => {
                let values: Vec<f32> = words
                    .map(|w| {
                        w.parse::<f32>()
                            .map_err(|_| err(format!("`{w}` is not a number")))
                    })
                    .collect::<Result<_>>()?;
                if values.len() < 3 {
                    return Err(err(format!(
                        "a vertex needs 3 coordinates, got {}",
                        values.len()
                    )));
                }
                builder
                    .positions
                    .push(Vec3::new(values[0], values[1], values[2]));
                if values.len() >= 6 {
                    colors
                        .push([3, 4, 5].map(|k| (values[k].clamp(0.0, 1.0) * 255.0).round() as u8));
                }
            }
            Some("f") => {
                corners.clear();
                let n = builder.positions.len() as i64;
                for w in words {
                    let first = w.split('/').next().unwrap_or("");
                    let i: i64 = first
                        .parse()
                        .map_err(|_| err(format!("`{w}` is not a vertex reference")))?;
                    let index = if i > 0 { i - 1 } else { n + i };
                    if i == 0 || index < 0 || index >= n {
                        return Err(err(format!(
                            "vertex reference {i} is out of range ({n} vertices so far)"
                        )));
                    }
                    corners.push(index as u32);
                }
                builder.add_polygon(corners.iter().copied());
            }
            Some("g" | "o") => builder.set_group(&words.collect::<Vec<_>>().join(" ")),
            _ => {}
        }
    }
    let mut file = builder.finish(FORMAT)?;
    if colors.len() == file.mesh.vertices.len() {
        file.mesh.vertices.colors = Some(colors);
    }
    Ok(file)
}
