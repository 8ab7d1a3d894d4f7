//! The salient-object network that finds an object's mask in a photo
//! (`godeform_model::salient`), on numpy arrays.

use std::path::PathBuf;

use godeform_model::salient::{self, PixelBox};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{Array, array, borrow};
use crate::error::IntoPy;
use crate::interrupt::{NETWORK, interruptible};
use crate::model::{open_backend, rgb_image};

/// U-2-Net loaded from its ONNX file (default: the small one in assets/salient/).
#[pyclass(module = "godeform._native")]
pub struct SalientNet {
    net: salient::SalientNet,
}

#[pymethods]
impl SalientNet {
    #[new]
    #[pyo3(signature = (weights = None, device = "auto"))]
    fn new(weights: Option<PathBuf>, device: &str) -> PyResult<Self> {
        let backend = open_backend(device)?;
        let weights = match weights {
            Some(w) => w,
            None => salient::default_weights().py_err()?,
        };
        Ok(SalientNet {
            net: salient::SalientNet::open(&weights, backend).py_err()?,
        })
    }

    /// The input side S the network reads.
    #[getter]
    fn size(&self) -> usize {
        self.net.size()
    }

    /// The network's first output (S, S) for a normalised input (S, S, 3) float32.
    fn run<'py>(&self, py: Python<'py>, input: &Bound<'py, PyAny>) -> PyResult<Array<'py, f32>> {
        let s = self.net.size();
        let x = borrow::<f32>(input, "input", 3, &[Some(s), Some(s), Some(3)])?;
        let values = x.slice()?;
        let out = interruptible(py, NETWORK, || self.net.run(values))?.py_err()?;
        array(py, out, &[s, s])
    }

    /// The soft mask (H, W) uint8 of an RGB image (H, W, 3) uint8, as `rembg` makes it.
    fn soft_mask<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
    ) -> PyResult<Array<'py, u8>> {
        let im = rgb_image(image, "image")?;
        let out = interruptible(py, NETWORK, || self.net.soft_mask(&im))?.py_err()?;
        array(py, out.pixels, &[im.height as usize, im.width as usize])
    }

    /// The object's mask (H, W) bool of an RGB image (H, W, 3) uint8, as `godeform
    /// deform --mask auto` finds it; `box` (x0, y0, x1, y1) in pixels picks the largest
    /// object in it.
    #[pyo3(signature = (image, r#box = None))]
    fn mask<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        r#box: Option<(u32, u32, u32, u32)>,
    ) -> PyResult<Array<'py, bool>> {
        let im = rgb_image(image, "image")?;
        let region = r#box
            .map(|(x0, y0, x1, y1)| {
                format!("{x0},{y0},{x1},{y1}")
                    .parse::<PixelBox>()
                    .map_err(|e| PyValueError::new_err(format!("box: {e}")))
            })
            .transpose()?;
        let out = interruptible(py, NETWORK, || self.net.mask(&im, region))?.py_err()?;
        array(py, out.pixels, &[im.height as usize, im.width as usize])
    }
}
