//! Hashed voxel grids for submanifold sparse convolution: the active voxels of a point
//! cloud and, for each, the index of its neighbour at every kernel offset.

use std::collections::HashMap;

use crate::error::{Error, Result};

/// For `n` active voxels and a kernel of `k` offsets, `table[i * k + o]` is the index of
/// voxel i's neighbour at offset o, or -1 where that voxel is not active. Submanifold:
/// the output sites are the input sites.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NeighborTable {
    /// Active voxels.
    pub n: usize,
    /// Kernel offsets (27 for 3 x 3 x 3).
    pub k: usize,
    /// `n x k` neighbour indices, -1 for none.
    pub table: Vec<i32>,
}

/// The neighbour table of the voxels at `coords` (integer grid coordinates, each voxel
/// once) for a cubic kernel of odd `size`; offsets run over (dz, dy, dx) in
/// lexicographic order, each from -size/2 to size/2, as in a dense Conv3d weight.
pub fn neighbor_table(coords: &[[i32; 3]], size: usize) -> Result<NeighborTable> {
    if size.is_multiple_of(2) {
        return Err(Error::shape(
            "neighbor_table",
            format!("the kernel size must be odd, got {size}"),
        ));
    }
    let mut index = HashMap::with_capacity(coords.len());
    for (i, c) in coords.iter().enumerate() {
        if let Some(first) = index.insert(*c, i as i32) {
            return Err(Error::shape(
                "neighbor_table",
                format!("voxels {first} and {i} both sit at {c:?}"),
            ));
        }
    }
    let r = (size / 2) as i32;
    let offsets: Vec<[i32; 3]> = (-r..=r)
        .flat_map(|dz| (-r..=r).flat_map(move |dy| (-r..=r).map(move |dx| [dx, dy, dz])))
        .collect();
    let mut table = Vec::with_capacity(coords.len() * offsets.len());
    for c in coords {
        for o in &offsets {
            table.push(
                *index
                    .get(&[c[0] + o[0], c[1] + o[1], c[2] + o[2]])
                    .unwrap_or(&-1),
            );
        }
    }
    Ok(NeighborTable {
        n: coords.len(),
        k: offsets.len(),
        table,
    })
}

/// The neighbour table of an `h x w` image grid (pixel `y w + x`) for a `k x k` kernel
/// (`k` odd) of dilation `d`: offsets `(dy, dx)` row by row, each `-(k/2)..=k/2` times
/// `d`, -1 beyond the image (zero padding).
pub fn grid_table(h: usize, w: usize, k: usize, d: usize) -> NeighborTable {
    let r = (k / 2) as i64;
    let (h, w, d) = (h as i64, w as i64, d as i64);
    let mut table = Vec::with_capacity((h * w) as usize * k * k);
    for y in 0..h {
        for x in 0..w {
            for dy in -r..=r {
                for dx in -r..=r {
                    let (ny, nx) = (y + dy * d, x + dx * d);
                    let inside = (0..h).contains(&ny) && (0..w).contains(&nx);
                    table.push(if inside { (ny * w + nx) as i32 } else { -1 });
                }
            }
        }
    }
    NeighborTable {
        n: (h * w) as usize,
        k: k * k,
        table,
    }
}
