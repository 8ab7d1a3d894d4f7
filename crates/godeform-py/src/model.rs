//! The Rust inference of the network (`godeform_model`) on numpy arrays: the whole
//! pipeline (`godeform.Model`: prepare a template, deform it onto images), and its
//! steps one by one for the parity tests against the PyTorch reference.

use std::path::PathBuf;
use std::sync::Arc;

use godeform_core::Vec3;
use godeform_core::render::Image;
use godeform_gpu::{Backend, DeviceChoice};
use godeform_model::isolate::{TRAINING_FILL, isolate};
use godeform_model::{GoDeform, PreparedTemplate as Prepared, Template, TemplateViews};
use pyo3::exceptions::{PyFileNotFoundError, PyValueError};
use pyo3::prelude::*;

use crate::arrays::{Array, Count, array, borrow};
use crate::error::IntoPy;
use crate::interrupt::{NETWORK, interruptible};

/// A prepared template (the cacheable template side), as arrays.
#[pyclass(module = "godeform._native")]
pub struct PreparedTemplate {
    inner: Prepared,
    views: usize,
    visible: usize,
    dim: usize,
}

#[pymethods]
impl PreparedTemplate {
    /// From arrays: points (N, 3), world_from_camera (K, 4, 4), global_tokens (K, D),
    /// visible_index (K, M) int64, visible_mask (K, M) bool, visible_features (K, M, D),
    /// and optionally parts (N,) int64, each point's part-label row (0: unknown).
    /// It has no `geometry`: the network computes the geometric features on each use.
    #[new]
    #[pyo3(signature = (points, world_from_camera, global_tokens, visible_index, visible_mask, visible_features, parts=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        points: &Bound<'_, PyAny>,
        world_from_camera: &Bound<'_, PyAny>,
        global_tokens: &Bound<'_, PyAny>,
        visible_index: &Bound<'_, PyAny>,
        visible_mask: &Bound<'_, PyAny>,
        visible_features: &Bound<'_, PyAny>,
        parts: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let p = crate::arrays::points(points, "points")?;
        let e = borrow::<f32>(
            world_from_camera,
            "world_from_camera",
            3,
            &[Some(4), Some(4)],
        )?;
        let k = e.shape()[0];
        let g = borrow::<f32>(global_tokens, "global_tokens", 2, &[None])?;
        let dim = g.shape()[1];
        let idx = borrow::<i64>(visible_index, "visible_index", 2, &[None])?;
        let m = idx.shape()[1];
        let mask = borrow::<bool>(visible_mask, "visible_mask", 2, &[Some(m)])?;
        let f = borrow::<f32>(
            visible_features,
            "visible_features",
            3,
            &[Some(m), Some(dim)],
        )?;
        let n = p.shape()[0];
        if g.shape()[0] != k || idx.shape()[0] != k || mask.shape()[0] != k || f.shape()[0] != k {
            return Err(PyValueError::new_err(format!(
                "every array must have the {k} views of world_from_camera first"
            )));
        }
        let index = idx
            .slice()?
            .iter()
            .map(|&i| {
                u32::try_from(i)
                    .ok()
                    .filter(|&i| (i as usize) < n)
                    .ok_or_else(|| {
                        PyValueError::new_err(format!("visible_index holds {i}, outside 0..{n}"))
                    })
            })
            .collect::<PyResult<_>>()?;
        let parts = match parts {
            None => None,
            Some(a) => {
                let rows = borrow::<i64>(a, "parts", 1, &[])?;
                if rows.shape()[0] != n {
                    return Err(PyValueError::new_err(format!(
                        "parts holds {} rows for {n} points",
                        rows.shape()[0]
                    )));
                }
                let rows = rows
                    .slice()?
                    .iter()
                    .map(|&r| {
                        u32::try_from(r).map_err(|_| {
                            PyValueError::new_err(format!("parts holds {r}, not a row index"))
                        })
                    })
                    .collect::<PyResult<Vec<u32>>>()?;
                Some(rows)
            }
        };
        let cameras = e
            .slice()?
            .chunks_exact(16)
            .map(|c| std::array::from_fn(|r| std::array::from_fn(|col| c[r * 4 + col])))
            .collect();
        Ok(PreparedTemplate {
            inner: Prepared {
                source_index: (0..p.points()?.len() as u32).collect(),
                points: p.points()?.to_vec(),
                world_from_camera: cameras,
                global_tokens: g.slice()?.to_vec(),
                visible_index: index,
                visible_mask: mask.slice()?.to_vec(),
                visible_features: f.slice()?.to_vec(),
                geometry: None,
                parts,
            },
            views: k,
            visible: m,
            dim,
        })
    }

    /// (N, 3) float32 template points (the deformed clouds are these, moved).
    #[getter]
    fn points<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, f32>> {
        let n = self.inner.points.len();
        let flat = godeform_core::geometry::cloud::flat_from_points(&self.inner.points).to_vec();
        array(py, flat, &[n, 3])
    }

    /// (N,) int64: the template file's point of each of `points` (`0..N` unless
    /// farthest point sampling kept N of a larger cloud), as `template_index` in the PLY
    /// `godeform deform` writes.
    #[getter]
    fn source_index<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, i64>> {
        let index = self
            .inner
            .source_index
            .iter()
            .map(|&i| i64::from(i))
            .collect();
        array(py, index, &[self.inner.source_index.len()])
    }

    /// (K, D) global tokens of the views.
    #[getter]
    fn global_tokens<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, f32>> {
        array(
            py,
            self.inner.global_tokens.clone(),
            &[self.views, self.dim],
        )
    }

    /// (K, M) int64 indices of the visible points.
    #[getter]
    fn visible_index<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, i64>> {
        array(
            py,
            self.inner
                .visible_index
                .iter()
                .map(|&i| i64::from(i))
                .collect(),
            &[self.views, self.visible],
        )
    }

    /// (K, M) bool, false for padding.
    #[getter]
    fn visible_mask<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, bool>> {
        array(
            py,
            self.inner.visible_mask.clone(),
            &[self.views, self.visible],
        )
    }

    /// (K, M, D) lifted features.
    #[getter]
    fn visible_features<'py>(&self, py: Python<'py>) -> PyResult<Array<'py, f32>> {
        array(
            py,
            self.inner.visible_features.clone(),
            &[self.views, self.visible, self.dim],
        )
    }

    /// (N, G) float32 features of the geometric encoder, which a prepared template keeps
    /// (step 6 depends on the points alone); None for one built from arrays.
    /// (N,) int64 part-label rows of the points (0: unknown), or None when unlabelled.
    #[getter]
    fn parts<'py>(&self, py: Python<'py>) -> PyResult<Option<Array<'py, i64>>> {
        self.inner
            .parts
            .as_ref()
            .map(|rows| {
                let v: Vec<i64> = rows.iter().map(|&r| i64::from(r)).collect();
                array(py, v, &[rows.len()])
            })
            .transpose()
    }

    #[getter]
    fn geometry<'py>(&self, py: Python<'py>) -> PyResult<Option<Array<'py, f32>>> {
        let n = self.inner.points.len();
        self.inner
            .geometry
            .as_ref()
            .map(|g| array(py, g.clone(), &[n, g.len() / n.max(1)]))
            .transpose()
    }
}

/// The network loaded from `weights` (safetensors; default: the embedded model) and
/// `config` (JSON; default: `model.json`, else `config.json`, beside the weights) on
/// `device` (`"auto"`, `"cpu"` or `"gpu"`).
#[pyclass(module = "godeform._native")]
pub struct Model {
    model: GoDeform,
}

/// Refuses an image array of more pixels than an image file may declare
/// (`godeform_core::io::image::max_pixels`), naming the argument `name`.
pub(crate) fn check_pixels(width: usize, height: usize, name: &str) -> PyResult<()> {
    godeform_core::io::image::check_size("image array", width as u64, height as u64)
        .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
}

/// The RGB image `(H, W, 3)` uint8 array `image` (the argument `name`) as an image,
/// within the pixel limit.
pub(crate) fn rgb_image(image: &Bound<'_, PyAny>, name: &str) -> PyResult<Image<[u8; 3]>> {
    let im = borrow::<u8>(image, name, 3, &[Some(3)])?;
    let (h, w) = (im.shape()[0], im.shape()[1]);
    check_pixels(w, h, name)?;
    let pixels = im.slice()?.chunks_exact(3).map(|p| [p[0], p[1], p[2]]);
    image_of(w, h, pixels.collect(), name)
}

/// An image of `width` x `height` `pixels` (row-major); an empty one is refused, naming
/// the argument `name`.
pub(crate) fn image_of<T>(
    width: usize,
    height: usize,
    pixels: Vec<T>,
    name: &str,
) -> PyResult<Image<T>> {
    let (Ok(w), Ok(h)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(PyValueError::new_err(format!("{name}: too large")));
    };
    if w == 0 || h == 0 {
        return Err(PyValueError::new_err(format!("{name}: an empty image")));
    }
    Ok(Image {
        width: w,
        height: h,
        pixels,
    })
}

/// The backend a `device` argument names (`"auto"`, `"cpu"`, `"gpu"`).
pub(crate) fn open_backend(device: &str) -> PyResult<Arc<dyn Backend>> {
    device
        .parse::<DeviceChoice>()
        .and_then(DeviceChoice::open)
        .py_err()
}

impl Model {
    fn backend(&self) -> &dyn Backend {
        self.model.backend()
    }

    /// `inner` with the sizes of this network.
    fn wrap(&self, inner: Prepared) -> PreparedTemplate {
        let c = &self.model.config;
        PreparedTemplate {
            inner,
            views: c.template.num_views,
            visible: c.template.num_visible,
            dim: c.encoder.hidden_size,
        }
    }

    fn tokens(
        &self,
        tokens: &Bound<'_, PyAny>,
        global: &Bound<'_, PyAny>,
    ) -> PyResult<(godeform_gpu::Tensor, Vec<f32>)> {
        let d = self.model.config.encoder.hidden_size;
        let t = borrow::<f32>(tokens, "target_tokens", 3, &[Some(d)])?;
        let g = borrow::<f32>(global, "target_global", 2, &[Some(d)])?;
        if g.shape()[0] != t.shape()[0] {
            return Err(PyValueError::new_err(
                "target_tokens and target_global need the same batch",
            ));
        }
        Ok((
            self.backend().upload(t.slice()?, t.shape()).py_err()?,
            g.slice()?.to_vec(),
        ))
    }
}

#[pymethods]
impl Model {
    #[new]
    #[pyo3(signature = (weights = None, config = None, device = "auto"))]
    fn new(weights: Option<PathBuf>, config: Option<PathBuf>, device: &str) -> PyResult<Self> {
        let backend = open_backend(device)?;
        let weights = match weights {
            Some(w) => w,
            None => godeform_model::default_model_dir()
                .map(|d| d.join("model.safetensors"))
                .ok_or_else(|| {
                    PyFileNotFoundError::new_err(
                        "no weights given and no embedded model in assets/model/ (train one: docs/TRAINING.md)",
                    )
                })?,
        };
        Ok(Model {
            model: GoDeform::open(&weights, config.as_deref(), backend).py_err()?,
        })
    }

    /// FNV-1a digest of the weights file (names these exact weights).
    #[getter]
    fn digest(&self) -> String {
        self.model.digest.clone()
    }

    /// Optimiser steps recorded in the weights (0: untrained).
    #[getter]
    fn trained_steps(&self) -> u64 {
        self.model.trained_steps()
    }

    /// The number N of template points the network deforms.
    #[getter]
    fn num_points(&self) -> usize {
        self.model.config.template.num_points
    }

    /// A prepared template from a file: a dataset shape folder, a mesh (PLY/OBJ, its
    /// surface sampled at N points), a point-only PLY, or a `.safetensors` cache written
    /// by `godeform template prepare` for these weights.
    fn prepare(&self, py: Python<'_>, template: PathBuf) -> PyResult<PreparedTemplate> {
        let inner = interruptible(py, NETWORK, || self.model.load_prepared(&template))?.py_err()?;
        Ok(self.wrap(inner))
    }

    /// A prepared template from points (M, 3) float32, M >= N (N kept by farthest point
    /// sampling), drawn in `colors` (M, 3) uint8 or grey, with `part_names` (M strings)
    /// as its part labels for a network with a part-label input.
    #[pyo3(signature = (points, colors = None, part_names = None))]
    fn prepare_points(
        &self,
        py: Python<'_>,
        points: &Bound<'_, PyAny>,
        colors: Option<&Bound<'_, PyAny>>,
        part_names: Option<Vec<String>>,
    ) -> PyResult<PreparedTemplate> {
        let p = crate::arrays::points(points, "points")?.points()?.to_vec();
        let colors = match colors {
            Some(c) => {
                let c = borrow::<u8>(c, "colors", 2, &[Some(3)])?;
                Some(
                    c.slice()?
                        .chunks_exact(3)
                        .map(|c| [c[0], c[1], c[2]])
                        .collect(),
                )
            }
            None => None,
        };
        let n = self.model.config.template.num_points;
        let inner = interruptible(py, NETWORK, || {
            let mut template = Template::from_points(p, colors, n)?;
            if let Some(names) = part_names {
                template = template.with_part_names(names)?;
            }
            self.model.prepare(&template)
        })?
        .py_err()?;
        Ok(self.wrap(inner))
    }

    /// Deforms `template` onto the object in each image ((H, W, 3) uint8 arrays), each
    /// isolated by its mask ((H, W) bool) when `masks` are given, framed at `mask_fill`:
    /// (points (B, N, 3) float32, primary views (B,)). Point i of each cloud is template
    /// point i moved.
    #[pyo3(signature = (template, images, masks = None, mask_fill = TRAINING_FILL, steps = Count(1)))]
    fn deform_images<'py>(
        &self,
        py: Python<'py>,
        template: PyRef<'py, PreparedTemplate>,
        images: Vec<Bound<'py, PyAny>>,
        masks: Option<Vec<Bound<'py, PyAny>>>,
        mask_fill: f32,
        steps: Count,
    ) -> PyResult<(Array<'py, f32>, Vec<usize>)> {
        let steps = steps.0;
        if let Some(m) = &masks
            && m.len() != images.len()
        {
            return Err(PyValueError::new_err(format!(
                "{} masks for {} images: give one mask per image",
                m.len(),
                images.len()
            )));
        }
        let mut loaded = Vec::with_capacity(images.len());
        for (i, image) in images.iter().enumerate() {
            let name = format!("images[{i}]");
            let rgb = rgb_image(image, &name)?;
            let rgb = match &masks {
                Some(m) => {
                    let name = format!("masks[{i}]");
                    let mask = borrow::<bool>(&m[i], &name, 2, &[None])?;
                    let (mh, mw) = (mask.shape()[0], mask.shape()[1]);
                    check_pixels(mw, mh, &name)?;
                    let mask = image_of(mw, mh, mask.slice()?.to_vec(), &name)?;
                    isolate(&rgb, &mask, mask_fill)
                        .map_err(|e| PyValueError::new_err(format!("images[{i}]: {e}")))?
                }
                None => rgb,
            };
            loaded.push(rgb);
        }
        let prepared = &template.inner;
        let n = prepared.points.len();
        let out = interruptible(py, NETWORK, || {
            self.model.deform_images(prepared, &loaded, steps)
        })?
        .py_err()?;
        let primaries = out.iter().map(|d| d.primary_view).collect();
        let flat: Vec<f32> = out
            .iter()
            .flat_map(|d| godeform_core::geometry::cloud::flat_from_points(&d.points).to_vec())
            .collect();
        Ok((array(py, flat, &[out.len(), n, 3])?, primaries))
    }

    /// The backend's name.
    #[getter]
    fn device(&self) -> String {
        self.backend().name()
    }

    /// The encoder input (3, S, S) float32 of an RGB image (H, W, 3) uint8, as the
    /// Hugging Face processor of the configured encoder prepares it.
    fn preprocess<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
    ) -> PyResult<Array<'py, f32>> {
        let im = borrow::<u8>(image, "image", 3, &[Some(3)])?;
        let (h, w) = (im.shape()[0], im.shape()[1]);
        check_pixels(w, h, "image")?;
        let s = self.model.config.encoder.image_size;
        let out = godeform_model::preprocess::preprocess(im.slice()?, w, h, &self.model.config)
            .py_err()?;
        array(py, out, &[3, s, s])
    }

    /// Encoder inputs (B, 3, S, S) -> (patch tokens (B, T, D), global tokens (B, D)).
    fn encode<'py>(
        &self,
        py: Python<'py>,
        pixels: &Bound<'py, PyAny>,
    ) -> PyResult<(Array<'py, f32>, Array<'py, f32>)> {
        let p = borrow::<f32>(pixels, "pixels", 4, &[Some(3), None, None])?;
        let b = self.backend();
        let (values, shape) = (p.slice()?, p.shape().to_vec());
        let out = interruptible(py, NETWORK, || {
            let x = b.upload(values, &shape)?;
            let o = self.model.encoder.forward(&x)?;
            Ok::<_, godeform_model::Error>((
                b.download(&o.patches)?,
                o.patches.shape().to_vec(),
                b.download(&o.global)?,
                o.global.shape().to_vec(),
            ))
        })?
        .py_err()?;
        Ok((array(py, out.0, &out.1)?, array(py, out.2, &out.3)?))
    }

    /// Step 2 for one template: points (N, 3), pixels (K, 3, S, S), intrinsics (K, 4),
    /// world_from_camera (K, 4, 4), depth (K, S, S).
    fn prepare_template(
        &self,
        py: Python<'_>,
        points: &Bound<'_, PyAny>,
        pixels: &Bound<'_, PyAny>,
        intrinsics: &Bound<'_, PyAny>,
        world_from_camera: &Bound<'_, PyAny>,
        depth: &Bound<'_, PyAny>,
    ) -> PyResult<PreparedTemplate> {
        let p = crate::arrays::points(points, "points")?;
        let px = borrow::<f32>(pixels, "pixels", 4, &[Some(3), None, None])?;
        let k = borrow::<f32>(intrinsics, "intrinsics", 2, &[Some(4)])?;
        let e = borrow::<f32>(
            world_from_camera,
            "world_from_camera",
            3,
            &[Some(4), Some(4)],
        )?;
        let d = borrow::<f32>(depth, "depth", 3, &[None, None])?;
        let b = self.backend();
        let views = TemplateViews {
            pixels: b.upload(px.slice()?, px.shape()).py_err()?,
            intrinsics: k
                .slice()?
                .chunks_exact(4)
                .map(|c| [c[0], c[1], c[2], c[3]])
                .collect(),
            world_from_camera: e
                .slice()?
                .chunks_exact(16)
                .map(|c| std::array::from_fn(|r| std::array::from_fn(|col| c[r * 4 + col])))
                .collect(),
            depth: d.slice()?.to_vec(),
        };
        let pts: Vec<Vec3> = p.points()?.to_vec();
        let inner =
            interruptible(py, NETWORK, || self.model.prepare_template(&pts, &views))?.py_err()?;
        Ok(self.wrap(inner))
    }

    /// Steps 3 to 8: the condition (B, N, width) for B templates and the targets'
    /// patch tokens (B, T, D) and global tokens (B, D).
    fn condition<'py>(
        &self,
        py: Python<'py>,
        templates: Vec<PyRef<'py, PreparedTemplate>>,
        target_tokens: &Bound<'py, PyAny>,
        target_global: &Bound<'py, PyAny>,
    ) -> PyResult<Array<'py, f32>> {
        let (tokens, global) = self.tokens(target_tokens, target_global)?;
        let refs: Vec<&Prepared> = templates.iter().map(|t| &t.inner).collect();
        let b = self.backend();
        let (values, shape) = interruptible(py, NETWORK, || {
            let c = self.model.condition(&refs, &tokens, &global)?;
            Ok::<_, godeform_model::Error>((b.download(&c)?, c.shape().to_vec()))
        })?
        .py_err()?;
        array(py, values, &shape)
    }

    /// The deformed templates (B, N, 3) after `steps` Euler steps of the flow.
    #[pyo3(signature = (templates, target_tokens, target_global, steps = Count(1)))]
    fn deform<'py>(
        &self,
        py: Python<'py>,
        templates: Vec<PyRef<'py, PreparedTemplate>>,
        target_tokens: &Bound<'py, PyAny>,
        target_global: &Bound<'py, PyAny>,
        steps: Count,
    ) -> PyResult<Array<'py, f32>> {
        let steps = steps.0;
        let (tokens, global) = self.tokens(target_tokens, target_global)?;
        let refs: Vec<&Prepared> = templates.iter().map(|t| &t.inner).collect();
        let clouds = interruptible(py, NETWORK, || {
            let c = self.model.condition(&refs, &tokens, &global)?;
            self.model.deform(&refs, &c, steps)
        })?
        .py_err()?;
        let n = clouds.first().map_or(0, Vec::len);
        let flat: Vec<f32> = clouds
            .iter()
            .flat_map(|c| godeform_core::geometry::cloud::flat_from_points(c).to_vec())
            .collect();
        array(py, flat, &[clouds.len(), n, 3])
    }

    /// v(x, t, c) (B, N, 3) for points x (B, N, 3), times t (B,) and condition c (B, N, width).
    fn velocity<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        t: &Bound<'py, PyAny>,
        c: &Bound<'py, PyAny>,
    ) -> PyResult<Array<'py, f32>> {
        let xs = crate::arrays::batch(x, "x")?;
        let ts = borrow::<f32>(t, "t", 1, &[])?;
        let cs = borrow::<f32>(c, "c", 3, &[None, None])?;
        let b = self.backend();
        let (xv, tv, cv, cshape) = (xs.slice()?, ts.slice()?, cs.slice()?, cs.shape().to_vec());
        let (values, shape) = interruptible(py, NETWORK, || {
            let ct = b.upload(cv, &cshape)?;
            let v = self.model.velocity(xv, tv, &ct)?;
            Ok::<_, godeform_model::Error>((b.download(&v)?, v.shape().to_vec()))
        })?
        .py_err()?;
        array(py, values, &shape)
    }
}
