//! Weighted neighbourhood graphs for the Laplacian and ARAP energies: uniform weights on
//! a k-NN graph of a point cloud, or cotangent weights on a triangle mesh.

use glam::{DVec3, Vec3};

use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;

/// A directed weighted graph over `N` vertices in CSR form: the neighbours of vertex `i`
/// are `neighbors[offsets[i]..offsets[i + 1]]` with the same range of `weights`.
#[derive(Clone, Debug, PartialEq)]
pub struct Graph {
    /// `N + 1` offsets into `neighbors` and `weights`.
    pub offsets: Vec<usize>,
    /// Neighbour vertex indices.
    pub neighbors: Vec<u32>,
    /// Edge weights.
    pub weights: Vec<f64>,
}

impl Graph {
    /// Number of vertices.
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Whether the graph has no vertex.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The edges leaving vertex `i`: `(neighbour, weight)`.
    pub fn edges(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let range = self.offsets[i]..self.offsets[i + 1];
        self.neighbors[range.clone()]
            .iter()
            .map(|&j| j as usize)
            .zip(self.weights[range].iter().copied())
    }

    /// The k-NN graph of `points`: each point linked to its `k` nearest other points
    /// (ties to the lower index) with uniform weight `1 / k`.
    pub fn knn(points: &[Vec3], k: usize) -> Result<Graph> {
        if k == 0 || k >= points.len() {
            return Err(Error::invalid(
                "k",
                format!(
                    "must be between 1 and N - 1 = {}, got {k}",
                    points.len().saturating_sub(1)
                ),
            ));
        }
        let found = crate::geometry::neighbors::knn(points, points, k + 1)?;
        let mut neighbors = Vec::with_capacity(points.len() * k);
        for (i, row) in found.indices.chunks_exact(k + 1).enumerate() {
            // Drop the point itself (not always first when points repeat), else the farthest.
            let own = row.iter().position(|&j| j as usize == i).unwrap_or(k);
            neighbors.extend(
                row.iter()
                    .enumerate()
                    .filter(|&(c, _)| c != own)
                    .map(|(_, &j)| j),
            );
        }
        let offsets = (0..=points.len()).map(|i| i * k).collect();
        Ok(Graph {
            offsets,
            weights: vec![1.0 / k as f64; neighbors.len()],
            neighbors,
        })
    }

    /// The cotangent graph of `mesh`: `w_ij = (cot alpha_ij + cot beta_ij) / 2` over the
    /// angles opposite edge ij (one angle on a boundary edge), in both directions; these
    /// are the off-diagonal entries of libigl's `cotmatrix`. A zero-area face is an error.
    pub fn cotangent(mesh: &TriMesh) -> Result<Graph> {
        mesh.validate()?;
        let p: Vec<DVec3> = mesh.positions().iter().map(|v| v.as_dvec3()).collect();
        let mut half = Vec::with_capacity(mesh.faces.len() * 3);
        for (f, face) in mesh.faces.iter().enumerate() {
            let twice_area = (p[face[1] as usize] - p[face[0] as usize])
                .cross(p[face[2] as usize] - p[face[0] as usize])
                .length();
            if !(twice_area > 0.0) {
                return Err(Error::invalid(
                    format!("face {f}"),
                    format!("is degenerate (zero area): {face:?}"),
                ));
            }
            for c in 0..3 {
                let (o, i, j) = (face[c] as usize, face[(c + 1) % 3], face[(c + 2) % 3]);
                let (ei, ej) = (p[i as usize] - p[o], p[j as usize] - p[o]);
                let cot = ei.dot(ej) / twice_area;
                half.push((i.min(j), i.max(j), 0.5 * cot));
            }
        }
        half.sort_unstable_by_key(|&(i, j, _)| (i, j));
        let mut edges: Vec<(u32, u32, f64)> = Vec::with_capacity(half.len());
        for (i, j, w) in half {
            match edges.last_mut() {
                Some(last) if last.0 == i && last.1 == j => last.2 += w,
                _ => edges.push((i, j, w)),
            }
        }
        Ok(Graph::from_symmetric_edges(mesh.vertices.len(), &edges))
    }

    /// A graph holding each undirected edge `(i, j, w)` in both directions.
    pub fn from_symmetric_edges(n: usize, edges: &[(u32, u32, f64)]) -> Graph {
        let mut degree = vec![0usize; n];
        for &(i, j, _) in edges {
            degree[i as usize] += 1;
            degree[j as usize] += 1;
        }
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        for d in &degree {
            offsets.push(offsets.last().copied().unwrap_or(0) + d);
        }
        let mut fill = offsets[..n].to_vec();
        let mut neighbors = vec![0u32; offsets[n]];
        let mut weights = vec![0f64; offsets[n]];
        for &(i, j, w) in edges {
            for (a, b) in [(i, j), (j, i)] {
                let slot = &mut fill[a as usize];
                neighbors[*slot] = b;
                weights[*slot] = w;
                *slot += 1;
            }
        }
        Graph {
            offsets,
            neighbors,
            weights,
        }
    }

    /// Checks that this graph fits `n` vertices.
    pub(crate) fn check_len(&self, what: &str, n: usize) -> Result<()> {
        if self.len() != n {
            return Err(Error::invalid(
                what,
                format!("has {n} points but the graph has {} vertices", self.len()),
            ));
        }
        Ok(())
    }
}

/// An energy value and its gradient with respect to the deformed positions.
#[derive(Clone, Debug, PartialEq)]
pub struct Energy {
    /// The energy, computed in f64.
    pub value: f64,
    /// dE/dx' for every deformed point.
    pub gradient: Vec<Vec3>,
}
