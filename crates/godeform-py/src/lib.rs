//! `godeform._native`: Python bindings of godeform-core and the network. Thin by design:
//! each function borrows its numpy inputs ([`arrays`]), releases the GIL, calls the
//! library, and hands back numpy arrays; errors become Python exceptions in one place
//! ([`error`]). One module per topic: [`metrics`], [`neighbors`], [`energies`],
//! [`fitting`], [`grasp`], [`sampling`], [`render`], [`io`] and the network, [`model`].

mod arrays;
mod energies;
mod error;
mod fitting;
mod grasp;
mod hand;
mod interrupt;
mod io;
mod mesh;
mod metrics;
mod model;
mod neighbors;
mod render;
mod salient;
mod sampling;

use pyo3::prelude::*;

/// Number of threads the Rust core computes with.
#[pyfunction]
fn threads() -> usize {
    godeform_core::threads()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(metrics::chamfer, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::chamfer_batch, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::emd, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::emd_batch, m)?)?;
    m.add_function(wrap_pyfunction!(neighbors::knn, m)?)?;
    m.add_function(wrap_pyfunction!(energies::laplacian, m)?)?;
    m.add_function(wrap_pyfunction!(energies::arap, m)?)?;
    m.add_function(wrap_pyfunction!(sampling::farthest_point_sampling, m)?)?;
    m.add_function(wrap_pyfunction!(fitting::fit, m)?)?;
    m.add_function(wrap_pyfunction!(fitting::refine_silhouette, m)?)?;
    m.add_function(wrap_pyfunction!(grasp::grasp_quality, m)?)?;
    m.add_function(wrap_pyfunction!(grasp::normals_at, m)?)?;
    m.add_function(wrap_pyfunction!(sampling::sample_surface, m)?)?;
    m.add_function(wrap_pyfunction!(sampling::normalize, m)?)?;
    m.add_function(wrap_pyfunction!(render::render_masks, m)?)?;
    m.add_function(wrap_pyfunction!(render::depth_points, m)?)?;
    m.add_function(wrap_pyfunction!(io::read_image, m)?)?;
    m.add_function(wrap_pyfunction!(io::read_mask, m)?)?;
    m.add("TRAINING_FILL", godeform_model::isolate::TRAINING_FILL)?;
    m.add_function(wrap_pyfunction!(io::read_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(io::write_ply, m)?)?;
    m.add_function(wrap_pyfunction!(threads, m)?)?;
    m.add_class::<neighbors::KdTree>()?;
    m.add_class::<model::Model>()?;
    m.add_class::<model::PreparedTemplate>()?;
    m.add_class::<salient::SalientNet>()?;
    m.add_class::<neighbors::Graph>()?;
    m.add_class::<mesh::BoundMesh>()?;
    m.add_class::<hand::Hand>()?;
    Ok(())
}
