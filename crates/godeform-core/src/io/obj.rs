//! Wavefront OBJ reading: `v` positions (with optional per-vertex colours), `f` faces in
//! any of the `i`, `i/t`, `i//n`, `i/t/n` forms with positive or negative (relative)
//! indices, polygons split into fans of triangles. Texture coordinates, normals,
//! groups and materials are skipped. A UTF-8 byte-order mark is ignored; faces with
//! fewer than 3 distinct vertices (`f 12 13`, which some exporters write for edges) are
//! skipped and counted, as trimesh and assimp do.

use std::path::Path;

use glam::Vec3;

use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;

const FORMAT: &str = "OBJ";

/// Reads an OBJ file into a mesh; skipped faces (fewer than 3 distinct vertices) are
/// reported once on stderr with their count.
pub fn read_obj(path: impl AsRef<Path>) -> Result<TriMesh> {
    let path = path.as_ref();
    let data = std::fs::read(path).map_err(|e| Error::from(e).in_file(path))?;
    let (mesh, skipped) = parse_obj_counted(&data).map_err(|e| e.in_file(path))?;
    if skipped > 0 {
        eprintln!(
            "warning: {}: skipped {skipped} faces with fewer than 3 distinct vertices",
            path.display()
        );
    }
    Ok(mesh)
}

/// Parses OBJ text into a mesh.
pub fn parse_obj(data: &[u8]) -> Result<TriMesh> {
    Ok(parse_obj_counted(data)?.0)
}

/// Parses OBJ text into a mesh and the number of faces skipped for having fewer than 3
/// distinct vertices.
pub fn parse_obj_counted(data: &[u8]) -> Result<(TriMesh, usize)> {
    let data = data.strip_prefix(b"\xef\xbb\xbf").unwrap_or(data);
    let text = String::from_utf8_lossy(data);
    let mut skipped = 0;
    let mut positions = Vec::new();
    let mut colors: Vec<[u8; 3]> = Vec::new();
    let mut faces = Vec::new();
    let mut polygon = Vec::new();
    let mut lines = text.lines().enumerate();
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
                positions.push(Vec3::new(values[0], values[1], values[2]));
                if values.len() >= 6 {
                    colors
                        .push([3, 4, 5].map(|k| (values[k].clamp(0.0, 1.0) * 255.0).round() as u8));
                }
            }
            Some("f") => {
                polygon.clear();
                for w in words {
                    let first = w.split('/').next().unwrap_or("");
                    let i: i64 = first
                        .parse()
                        .map_err(|_| err(format!("`{w}` is not a vertex reference")))?;
                    let n = positions.len() as i64;
                    let index = if i > 0 { i - 1 } else { n + i };
                    if i == 0 || index < 0 || index >= n {
                        return Err(err(format!(
                            "vertex reference {i} is out of range ({n} vertices so far)"
                        )));
                    }
                    // A vertex repeated in a row adds no corner.
                    if polygon.last() != Some(&(index as u32)) {
                        polygon.push(index as u32);
                    }
                }
                if polygon.len() > 1 && polygon.first() == polygon.last() {
                    polygon.pop();
                }
                let mut distinct = polygon.clone();
                distinct.sort_unstable();
                distinct.dedup();
                if distinct.len() < 3 {
                    skipped += 1;
                    continue;
                }
                for t in 1..polygon.len() - 1 {
                    faces.push([polygon[0], polygon[t], polygon[t + 1]]);
                }
            }
            _ => {}
        }
    }
    if positions.is_empty() {
        return Err(Error::format(FORMAT, "the file has no vertices"));
    }
    let mut mesh = TriMesh::new(positions, faces);
    if colors.len() == mesh.vertices.len() {
        mesh.vertices.colors = Some(colors);
    }
    mesh.validate()?;
    Ok((mesh, skipped))
}
