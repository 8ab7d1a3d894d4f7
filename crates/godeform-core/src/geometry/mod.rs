//! Point clouds and meshes and what is computed on them: the types ([`cloud`], [`mesh`]),
//! the canonical frame ([`frame`]), neighbour queries ([`neighbors`]), the paper's metrics
//! ([`chamfer`], [`emd`]), the deformation energies on a neighbour graph ([`graph`],
//! [`laplacian`], [`arap`] with feature `arap`), a deformation of points carried to a mesh
//! ([`mesh_deform`], features `arap` and `parry`), surface sampling ([`sampling`]) and
//! attribute transfer through a correspondence ([`transfer`]). With `io` this floor is what
//! `cargo add godeform-core` is for; it uses nothing of the other floors.

#[cfg(feature = "arap")]
pub mod arap;
pub mod chamfer;
pub mod cloud;
pub mod emd;
pub mod frame;
pub mod graph;
pub mod laplacian;
pub mod mesh;
#[cfg(all(feature = "arap", feature = "parry"))]
pub mod mesh_deform;
pub mod neighbors;
pub mod sampling;
pub mod transfer;
