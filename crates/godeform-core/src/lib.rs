//! # godeform-core
//!
//! The geometry under godeform: exact and fast point-cloud metrics, neighbour queries,
//! deformation energies with gradients, and mesh/point-cloud IO. The crate is cut into
//! floors, each a module folder that uses only the floors above it in this list:
//!
//! - [`geometry`]: clouds, meshes, the canonical frame, neighbours, Chamfer, EMD, graphs,
//!   the Laplacian and ARAP energies, sampling, attribute transfer;
//! - [`render`]: cameras, the CPU rasteriser, ray-cast visibility;
//! - [`fit`]: the `fit` baseline, `model+fit`, the silhouette refinement and its L-BFGS;
//! - [`grasp`]: force closure and grasp quality;
//! - [`hand`]: multi-fingered hands read from MJCF, their kinematics, grasp synthesis;
//! - [`io`]: mesh, array, image, camera, grasp and recording formats;
//! - [`data`]: the procedural shapes, the dataset protocol and its appearances, evaluation;
//!
//! beside the shared [`error`], [`cancel`], [`rng`], [`simd`] and [`paths`].
//!
//! Conventions:
//!
//! - Points are `f32` [`glam::Vec3`]; a flat `N x 3` row-major `f32` slice converts
//!   without copying ([`geometry::cloud::points_from_flat`]).
//! - The canonical object frame is y up, centred at the bounding-box centre, scaled to a
//!   bounding-box diagonal of 1 ([`geometry::frame`]).
//! - Metrics follow the GODeform paper: Chamfer is squared L2 both ways
//!   ([`geometry::chamfer::chamfer`]); EMD is the mean unsquared L2 cost of the optimal bijection
//!   ([`geometry::emd::emd`]).
//! - Every function that takes user data returns [`Result`]; bad input (NaN, empty
//!   clouds, mismatched sizes, malformed files) is an [`Error`] naming what is wrong.
//!
//! ```
//! use godeform_core::geometry::chamfer::{chamfer, ChamferOptions};
//! use godeform_core::geometry::emd::{emd, EmdOptions};
//! use godeform_core::Vec3;
//!
//! let a = vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0)];
//! let b = vec![Vec3::new(1.0, 0.0, 0.5), Vec3::new(0.0, 0.0, 0.5)];
//! let cd = chamfer(&a, &b, ChamferOptions::default())?;
//! assert_eq!(cd.nearest_in_b, [1, 0]);
//! assert!((cd.distance - 0.5).abs() < 1e-6); // 0.25 each way
//! let e = emd(&a, &b, EmdOptions::default())?;
//! assert_eq!(e.assignment, [1, 0]);
//! assert!((e.distance - 0.5).abs() < 1e-6);
//! # Ok::<(), godeform_core::Error>(())
//! ```
//!
//! Reading a mesh (PLY, OBJ; [`io::read_mesh`] picks the reader by extension), sampling
//! its surface and finding nearest neighbours:
//!
//! ```
//! # #[cfg(feature = "io")] {
//! use godeform_core::io::read_mesh;
//! use godeform_core::geometry::neighbors::knn;
//! use godeform_core::geometry::sampling::{farthest_point_sampling, sample_surface};
//!
//! // A unit square of two triangles, as a file would hold it.
//! let path = std::env::temp_dir().join(format!("godeform-doc-{}.obj", std::process::id()));
//! std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n")?;
//! let mesh = read_mesh(&path)?;
//! std::fs::remove_file(&path)?;
//! assert_eq!((mesh.vertices.positions.len(), mesh.faces.len()), (4, 2));
//!
//! // 2000 points uniform by area (seeded), then 64 of them spread by farthest-point sampling.
//! let samples = sample_surface(&mesh, 2000, 7)?;
//! assert!(samples.positions.iter().all(|p| p.z == 0.0 && p.x >= 0.0 && p.x <= 1.0));
//! let spread = farthest_point_sampling(&samples.positions, 64, 0)?;
//! assert_eq!(spread.len(), 64);
//!
//! // The 3 nearest samples of each corner, nearest first (squared distances).
//! let found = knn(&samples.positions, &mesh.vertices.positions, 3)?;
//! assert_eq!(found.indices.len(), 4 * 3);
//! assert!(found.sq_dists.chunks(3).all(|d| d[0] <= d[1] && d[1] <= d[2] && d[2] < 0.01));
//! # }
//! # Ok::<(), godeform_core::Error>(())
//! ```
//!
//! ## Features
//! - `io` (default): PLY, OBJ and NPY reading and writing, PNG, JPEG, WebP, TIFF and BMP images, camera
//!   JSON, camera frames of recordings ([`io`]), the dataset protocol ([`data::dataset`]) and
//!   the dataset's appearances ([`data::appearance`]) (png, image, jpeg-encoder, serde,
//!   serde_json, serde_path_to_error, base64).
//! - `kdtree` (default): [`geometry::neighbors::KdTree`]; Chamfer uses it for large clouds. No dependencies.
//! - `parallel` (default): rayon for batch queries, Chamfer, EMD cost matrices, ARAP.
//! - `arap` (default): [`geometry::arap`] (nalgebra for the 3x3 SVD) and the [`fit`] baseline;
//!   with `io` also [`data::eval`].
//! - `parry` (default): [`render::visibility`], exact ray casts against meshes (parry3d).
//! - `grasp` (default): [`grasp`], force closure and the epsilon quality with exact
//!   friction cones (clarabel, nalgebra), and the grasp JSON format.
//! - `mcap`: `io::mcap`, streamed reading of MCAP recordings (zstd and lz4 for their
//!   chunks).
//!
//! With no features the crate depends on glam, bytemuck and thiserror only.

#![warn(missing_docs)]

pub mod cancel;
pub mod data;
pub mod error;
pub mod fit;
pub mod geometry;
#[cfg(feature = "grasp")]
pub mod grasp;
#[cfg(feature = "hand")]
pub mod hand;
#[cfg(feature = "io")]
pub mod io;
mod parallel;
pub mod paths;
pub mod render;
pub mod rng;
pub mod simd;

pub use error::{Error, Result};
pub use geometry::cloud::{Batch, PointCloud};
pub use geometry::mesh::TriMesh;
pub use parallel::threads;

/// Re-export of the vector type used throughout.
pub use glam::Vec3;

/// The crate README's examples, compiled and run as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
