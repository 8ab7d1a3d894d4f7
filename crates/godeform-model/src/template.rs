//! Templates for the network: reading one (a dataset shape folder, a mesh, or a
//! point-only PLY), rendering its K views on the template rig, preparing it (the
//! template side of a deformation, done once), and reading a prepared template back
//! from the cache file `godeform template prepare` writes.

use std::path::Path;

use godeform_core::TriMesh;
use godeform_core::Vec3;
use godeform_core::data::appearance::PLAIN_COLOR;
use godeform_core::geometry::cloud::PointCloud;
use godeform_core::geometry::sampling::{farthest_point_sampling, sample_surface};
use godeform_core::io::npy::{NpyData, read_npy};
use godeform_core::io::read_mesh;
use godeform_core::render::camera::{Camera, template_rig};
use godeform_core::render::{
    FaceColors, RenderOptions, part_color, render_mesh, splat_colors, splat_points,
};

use crate::error::{Error, Result};
use crate::network::{GoDeform, PreparedTemplate, TemplateViews};
use crate::preprocess::preprocess;
use crate::weights::Weights;

/// World radius of the splats that draw a point-only template's views.
pub const SPLAT_RADIUS: f32 = 0.015;

/// A template's points and what its views are rendered from.
#[derive(Clone, Debug)]
pub struct Template {
    /// The N points the network deforms (world units, the dataset's frame).
    pub points: Vec<Vec3>,
    /// The template's points as read ([`read_points`]), with their properties (part
    /// labels, contact maps); `points[i]` is `source.positions[source_index[i]]`.
    pub source: PointCloud,
    /// The source point of each of `points` (farthest point sampling keeps N of a
    /// larger cloud; `0..N` otherwise): what `template_index` in a result refers to.
    pub source_index: Vec<u32>,
    /// The part name of each of `points`, for a dataset shape folder with part labels
    /// (`points.ply`'s `part` and `parts.json` naming at least two parts; one name, as an
    /// imported mesh has, counts as none): the network's part-label input.
    pub part_names: Option<Vec<String>>,
    /// The surface and a colour per face, when there is one.
    mesh: Option<(TriMesh, Vec<[u8; 3]>)>,
    /// A colour per point, for point-only templates.
    colors: Vec<[u8; 3]>,
}

fn template_error(path: &Path, reason: impl Into<String>) -> Error {
    Error::Template {
        file: path.display().to_string(),
        reason: reason.into(),
    }
}

/// An input error of a template read from `path` restated as naming the file.
fn naming(path: &Path) -> impl Fn(Error) -> Error + '_ {
    move |e| match e {
        Error::Input { reason, .. } => template_error(path, reason),
        Error::Core(e) => template_error(path, format!("sampling: {e}")),
        other => other,
    }
}

/// The points of the template at `path`, as every command reads them: a dataset shape
/// folder's `points.ply`, a point file's vertices (with their properties and colours),
/// or `count` samples of a mesh's surface (seed 0).
pub fn read_points(path: &Path, count: usize) -> Result<PointCloud> {
    Ok(read_source(path, count)?.0)
}

/// [`read_points`], and the mesh of a mesh file (a folder's surface is its `mesh.ply`).
fn read_source(path: &Path, count: usize) -> Result<(PointCloud, Option<TriMesh>)> {
    if path.is_dir() {
        let points = path.join("points.ply");
        if !points.is_file() {
            return Err(template_error(
                path,
                "a folder template is a dataset shape folder, with points.ply; this one has none",
            ));
        }
        return Ok((read_mesh(points)?.vertices, None));
    }
    let mesh = read_mesh(path)?;
    if mesh.faces.is_empty() {
        return Ok((mesh.vertices, None));
    }
    let samples = sample_surface(&mesh, count, 0).map_err(|e| naming(path)(e.into()))?;
    Ok((PointCloud::from_positions(samples.positions), Some(mesh)))
}

impl Template {
    /// Reads a template with `n` points: a dataset shape folder (`mesh.ply`,
    /// `points.ply`, part colours from `face_parts.npy`), a mesh file (its surface
    /// sampled at `n` points, grey), or a point-only PLY (its colours or grey); a cloud
    /// of more than `n` points keeps `n` by farthest point sampling.
    pub fn read(path: &Path, n: usize) -> Result<Template> {
        let (source, mesh) = read_source(path, n)?;
        let names = if path.is_dir() {
            godeform_core::data::dataset::point_parts(path, &source)?
        } else {
            None
        };
        let surface = if path.is_dir() {
            let mesh = read_mesh(path.join("mesh.ply"))?;
            let parts = read_npy(path.join("face_parts.npy"))?;
            let NpyData::U32(parts) = parts.data else {
                return Err(template_error(
                    path,
                    "face_parts.npy must hold uint32 labels",
                ));
            };
            if parts.len() != mesh.faces.len() {
                return Err(template_error(
                    path,
                    format!("{} part labels for {} faces", parts.len(), mesh.faces.len()),
                ));
            }
            let colors = parts.iter().map(|&p| part_color(p)).collect();
            Some((mesh, colors))
        } else {
            mesh.map(|m| {
                let colors = vec![PLAIN_COLOR; m.faces.len()];
                (m, colors)
            })
        };
        let template = Template::from_source(source, surface, n).map_err(naming(path))?;
        match names {
            Some(names) => template.with_part_names(names).map_err(naming(path)),
            None => Ok(template),
        }
    }

    /// The template with `names`, one part name per source point, as its labels (kept
    /// for its N points; every point of one name counts as unlabelled, as an imported
    /// mesh's single part). A count other than the source's is an error.
    pub fn with_part_names(mut self, names: Vec<String>) -> Result<Template> {
        if names.len() != self.source.len() {
            return Err(Error::input(
                "template",
                format!(
                    "{} part names for {} points",
                    names.len(),
                    self.source.len()
                ),
            ));
        }
        self.part_names = names.iter().any(|name| *name != names[0]).then(|| {
            self.source_index
                .iter()
                .map(|&i| names[i as usize].clone())
                .collect()
        });
        Ok(self)
    }

    /// A mesh template: its surface sampled at `n` points (seed 0), its views grey.
    pub fn from_mesh(mesh: TriMesh, n: usize) -> Result<Template> {
        let source = PointCloud::from_positions(sample_surface(&mesh, n, 0)?.positions);
        let colors = vec![PLAIN_COLOR; mesh.faces.len()];
        Template::from_source(source, Some((mesh, colors)), n)
    }

    /// A point-only template: `n` of `points` kept by farthest point sampling (from
    /// point 0; all of them when there are `n`), drawn as splats in `colors` (one per
    /// point) or grey. Fewer than `n` points is an error.
    pub fn from_points(
        points: Vec<Vec3>,
        colors: Option<Vec<[u8; 3]>>,
        n: usize,
    ) -> Result<Template> {
        if let Some(c) = &colors
            && c.len() != points.len()
        {
            return Err(Error::input(
                "template",
                format!("{} colours for {} points", c.len(), points.len()),
            ));
        }
        let mut source = PointCloud::from_positions(points);
        source.colors = colors;
        Template::from_source(source, None, n)
    }

    /// `n` points of `source` (farthest point sampling from point 0 when it has more)
    /// under `surface`, or splats in the source's colours (grey without) when none.
    fn from_source(
        source: PointCloud,
        surface: Option<(TriMesh, Vec<[u8; 3]>)>,
        n: usize,
    ) -> Result<Template> {
        let points = &source.positions;
        if points.len() < n {
            return Err(Error::input(
                "template",
                format!("{} template points, the network needs {n}", points.len()),
            ));
        }
        check_frame(points)?;
        let source_index = if points.len() > n {
            farthest_point_sampling(points, n, 0)?
        } else {
            (0..points.len() as u32).collect()
        };
        let colors = match (&surface, &source.colors) {
            (Some(_), _) => Vec::new(),
            (None, Some(c)) => source_index.iter().map(|&i| c[i as usize]).collect(),
            (None, None) => vec![PLAIN_COLOR; source_index.len()],
        };
        Ok(Template {
            points: source_index.iter().map(|&i| points[i as usize]).collect(),
            source,
            source_index,
            part_names: None,
            mesh: surface,
            colors,
        })
    }
}

/// The bounding-box diagonals a template may have: the network was trained on
/// templates in the canonical frame (diagonal 1), and one far from it (millimetres,
/// metres) is deformed as if it were another shape.
pub const DIAGONAL_RANGE: (f32, f32) = (0.25, 4.0);

/// Refuses points that are not finite, all coincide, or whose bounding box is not about
/// the canonical frame's size ([`DIAGONAL_RANGE`]), with what to do about it.
fn check_frame(points: &[Vec3]) -> Result<()> {
    if let Some(i) = points.iter().position(|p| !p.is_finite()) {
        return Err(Error::input("template", format!("point {i} is not finite")));
    }
    let (lo, hi) = points.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    let diagonal = (hi - lo).length();
    let (min, max) = DIAGONAL_RANGE;
    if diagonal <= f32::EPSILON {
        return Err(Error::input(
            "template",
            "all its points coincide: a template needs a shape",
        ));
    }
    if !(min..=max).contains(&diagonal) {
        return Err(Error::input(
            "template",
            format!(
                "its bounding-box diagonal is {diagonal:.4} in its file's units, but templates are in the canonical frame (centred, diagonal 1; docs/MODEL.md, Conventions), and the network accepts {min} to {max}: a mesh in millimetres or metres must be scaled by 1/{diagonal:.4} first (godeform.normalize in Python does it)"
            ),
        ));
    }
    Ok(())
}

impl GoDeform {
    /// The K template cameras at the encoder's image size (the dataset's template rig).
    pub fn template_cameras(&self) -> Result<Vec<Camera>> {
        let s = self.config.encoder.image_size as u32;
        Ok(template_rig(self.config.template.num_views, s)?)
    }

    /// Renders the template's K views as the network was trained to see them (part
    /// colours, or one grey when `template.views_appearance` is `plain`) with their
    /// depth maps, preprocessed for the encoder.
    pub fn template_views(&self, template: &Template) -> Result<TemplateViews> {
        let cams = self.template_cameras()?;
        let s = self.config.encoder.image_size;
        let (mut pixels, mut depth) = (Vec::new(), Vec::new());
        let plain = self.config.template.views_appearance == "plain";
        let plain_points = vec![PLAIN_COLOR; template.points.len()];
        for camera in &cams {
            let (rgb, d) = match &template.mesh {
                Some((mesh, colors)) => {
                    let colors = if plain {
                        FaceColors::Uniform(PLAIN_COLOR)
                    } else {
                        FaceColors::PerFace(colors)
                    };
                    let r = render_mesh(mesh, colors, camera, &RenderOptions::default())?;
                    (r.rgb, r.depth)
                }
                None => {
                    let colors = if plain {
                        &plain_points
                    } else {
                        &template.colors
                    };
                    let background = RenderOptions::default().background;
                    let rgb =
                        splat_colors(&template.points, colors, camera, SPLAT_RADIUS, background)?;
                    (rgb, splat_points(&template.points, camera, SPLAT_RADIUS)?.1)
                }
            };
            let bytes: Vec<u8> = rgb.pixels.iter().flatten().copied().collect();
            pixels.extend(preprocess(&bytes, s, s, &self.config)?);
            depth.extend(d.pixels);
        }
        Ok(TemplateViews {
            pixels: self.backend().upload(&pixels, &[cams.len(), 3, s, s])?,
            intrinsics: cams
                .iter()
                .map(|c| {
                    let k = c.intrinsics;
                    [k.fx, k.fy, k.cx, k.cy]
                })
                .collect(),
            world_from_camera: cams.iter().map(|c| c.world_from_camera.to_rows()).collect(),
            depth,
        })
    }

    /// Renders the template's views and prepares it (step 2 of the network): what every
    /// deformation of this template shares.
    pub fn prepare(&self, template: &Template) -> Result<PreparedTemplate> {
        let views = self.template_views(template)?;
        let mut prepared = self.prepare_template(&template.points, &views)?;
        prepared.source_index = template.source_index.clone();
        if !self.config.part_labels.is_empty() {
            prepared.parts = template
                .part_names
                .as_deref()
                .map(|names| self.config.part_rows(Some(names), names.len()));
        }
        Ok(prepared)
    }

    /// A prepared template from `path`: a cache file written by `godeform template
    /// prepare` (`.safetensors`, for these weights), or any template source of
    /// [`Template::read`], prepared now.
    pub fn load_prepared(&self, path: &Path) -> Result<PreparedTemplate> {
        let c = &self.config;
        if path.extension().is_some_and(|e| e == "safetensors") {
            let mut w = Weights::read(path)?;
            let (mut t, digest) = PreparedTemplate::from_weights_file(
                &mut w,
                c.template.num_views,
                c.template.num_visible,
                c.encoder.hidden_size,
                c.geometry.out_dim,
            )?;
            if digest != self.digest {
                return Err(template_error(
                    path,
                    format!(
                        "prepared with other weights ({digest}, these are {}); prepare it again",
                        self.digest
                    ),
                ));
            }
            // A cache written before templates kept their geometric features.
            if t.geometry.is_none() {
                t.geometry = Some(self.geometry_features(&t.points)?);
            }
            return Ok(t);
        }
        let template = Template::read(path, c.template.num_points)?;
        self.prepare(&template)
    }
}
