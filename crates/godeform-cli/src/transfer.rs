//! `godeform transfer`: per-point template attributes (contact maps, part labels) and
//! keypoints moved onto a deformed template through its correspondence, and onto a
//! separate target cloud or mesh by nearest neighbours.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use godeform_core::Vec3;
use godeform_core::geometry::cloud::{PointCloud, Scalars};
use godeform_core::geometry::transfer::{by_correspondence, by_nearest, keypoints};
use godeform_core::io::npy::{NpyArray, NpyData, read_npy, write_npy};
use godeform_core::io::ply::{Encoding, read_ply, write_ply_cloud};
use godeform_core::io::read_mesh;
use godeform_core::render::camera::{Intrinsics, orbit_camera};
use godeform_core::render::{part_color, splat_colors};
use godeform_model::Template;
use godeform_model::template::read_points;
use serde_json::json;

use crate::Format;
use crate::template::ModelArgs;

/// Where a deformed template comes from: a deformation's PLY, or the network run on a
/// target image (shared by `godeform transfer` and `godeform grasp`).
#[derive(clap::Args)]
pub struct Source {
    /// The template whose points carry what is transferred (a point cloud, a dataset
    /// shape folder, or a mesh sampled at --points).
    #[arg(long)]
    template: Option<PathBuf>,
    /// Points sampled from a mesh template [default: 1024; with --image, the network's
    /// own count, and no other].
    #[arg(long)]
    points: Option<usize>,
    /// The deformed template (`godeform deform` / `fit` output, with `template_index`).
    #[arg(long, conflicts_with = "image")]
    deformed: Option<PathBuf>,
    /// Or a target image: deform the template onto it with the network first.
    #[arg(long)]
    image: Option<PathBuf>,
    #[command(flatten)]
    model: ModelArgs,
}

impl Source {
    /// The target image, when the deformation is the network's on it (`--image`).
    pub fn image(&self) -> Option<&std::path::Path> {
        self.image.as_deref()
    }

    /// The template's path (`--template`).
    pub fn template_path(&self) -> Option<&std::path::Path> {
        self.template.as_deref()
    }
}

/// A template and its deformation.
pub struct Deformed {
    /// The template's points and their properties.
    pub template: PointCloud,
    /// The deformed points; point i is template point `index[i]`.
    pub points: Vec<Vec3>,
    /// The template point of each deformed point.
    pub index: Vec<u32>,
}

impl Deformed {
    /// The deformed position of each template point (the template's own where the
    /// deformation leaves a point out).
    pub fn in_template_order(&self) -> Vec<Vec3> {
        let mut out = self.template.positions.clone();
        for (p, &i) in self.points.iter().zip(&self.index) {
            out[i as usize] = *p;
        }
        out
    }
}

impl Source {
    /// Reads the template and its deformation (running the network for --image).
    pub fn load(&self) -> Result<Deformed> {
        let Some(template_path) = &self.template else {
            bail!(
                "give the template: --template t.ply (a point cloud, a dataset shape folder or a mesh)"
            );
        };
        match (&self.deformed, &self.image) {
            (Some(path), _) => {
                let template = read_points(template_path, self.points.unwrap_or(1024))?;
                let cloud = read_ply(path)?.vertices;
                let index = match cloud.property("template_index") {
                    Some(Scalars::U32(v)) => v.clone(),
                    Some(Scalars::I32(v)) => match v.iter().find(|&&i| i < 0) {
                        Some(bad) => bail!("{}: template_index {bad} is negative", path.display()),
                        None => v.iter().map(|&i| i as u32).collect(),
                    },
                    Some(_) => bail!(
                        "{}: template_index must be an integer property",
                        path.display()
                    ),
                    None => (0..cloud.len() as u32).collect(),
                };
                if let Some(&bad) = index.iter().find(|&&i| i as usize >= template.len()) {
                    bail!(
                        "{}: template_index {bad} for a {}-point template",
                        path.display(),
                        template.len()
                    );
                }
                Ok(Deformed {
                    template,
                    points: cloud.positions,
                    index,
                })
            }
            (None, Some(image)) => {
                let (model, _) = self.model.load(false)?;
                let n = model.config.template.num_points;
                if let Some(p) = self.points.filter(|&p| p != n) {
                    bail!(
                        "--points {p}: with --image the network samples a mesh template at its own {n} points"
                    );
                }
                let template = Template::read(template_path, n)?;
                let prepared = model.prepare(&template)?;
                let im = godeform_core::io::image::read_rgb(image)?;
                let out = model.deform_images(&prepared, &[im], 1)?;
                let points = out.into_iter().next().map(|d| d.points);
                Ok(Deformed {
                    points: points.unwrap_or_default(),
                    index: template.source_index,
                    template: template.source,
                })
            }
            (None, None) => bail!("give --deformed d.ply or --image x.png"),
        }
    }
}

/// Arguments of `godeform transfer`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    source: Source,
    /// The attributes: a .npy with one value per template point (floats: a scalar map;
    /// integers: labels), or a PLY of the template whose extra vertex properties are
    /// transferred. Default: the template's own extra properties.
    #[arg(long)]
    attributes: Option<PathBuf>,
    /// Keypoints on the template, JSON `{"name": [x, y, z], ...}`.
    #[arg(long)]
    keypoints: Option<PathBuf>,
    /// A target cloud or mesh (its vertices) to carry the attributes onto as well.
    #[arg(long)]
    onto: Option<PathBuf>,
    /// Output PLY: the deformed points (or the --onto points) with the attributes.
    #[arg(long, default_value = "transferred.ply")]
    out: PathBuf,
    /// Also write the first attribute on the output points as .npy.
    #[arg(long)]
    npy: Option<PathBuf>,
    /// Also write a PNG: the first attribute on the template and on the result.
    #[arg(long)]
    render: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// Properties written by godeform's own outputs, not template attributes.
const NOT_ATTRIBUTES: [&str; 4] = ["template_index", "dx", "dy", "dz"];

/// Per-point attributes of `cloud`: from `path` (a .npy of one value per point, named
/// after the file, or a PLY whose extra vertex properties are taken), else the cloud's
/// own extra properties.
pub fn read_attributes(
    path: Option<&std::path::Path>,
    cloud: &PointCloud,
) -> Result<Vec<(String, Scalars)>> {
    let from_cloud = |cloud: &PointCloud| -> Vec<(String, Scalars)> {
        cloud
            .properties
            .iter()
            .filter(|p| !NOT_ATTRIBUTES.contains(&p.name.as_str()))
            .map(|p| (p.name.clone(), p.values.clone()))
            .collect()
    };
    let found = match path {
        None => from_cloud(cloud),
        Some(path) if path.extension().is_some_and(|e| e == "npy") => {
            let a = read_npy(path)?;
            let name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "value".into());
            let values = match (&a.shape[..], a.data) {
                ([_], NpyData::F32(v)) => Scalars::F32(v),
                ([_], NpyData::F64(v)) => Scalars::F64(v),
                ([_], NpyData::I32(v)) => Scalars::I32(v),
                ([_], NpyData::U32(v)) => Scalars::U32(v),
                ([_], NpyData::U8(v)) => Scalars::U8(v),
                ([_], NpyData::I64(v)) => Scalars::I32(v.iter().map(|&x| x as i32).collect()),
                (shape, _) => bail!(
                    "{}: attributes must be a 1-D array, got shape {shape:?}",
                    path.display()
                ),
            };
            vec![(name, values)]
        }
        Some(path) => from_cloud(&read_ply(path)?.vertices),
    };
    if found.is_empty() {
        bail!("no attributes: give --attributes (a .npy or a PLY with extra vertex properties)");
    }
    for (name, v) in &found {
        if v.len() != cloud.len() {
            bail!(
                "attribute {name:?} has {} values for {} points",
                v.len(),
                cloud.len()
            );
        }
    }
    Ok(found)
}

/// Colours of an attribute: part colours for integer labels, a blue-to-red ramp over
/// the template's range for scalars.
fn colors(values: &Scalars, range: (f64, f64)) -> Vec<[u8; 3]> {
    (0..values.len())
        .map(|i| {
            let v = values.get_f64(i).unwrap_or(0.0);
            match values {
                Scalars::F32(_) | Scalars::F64(_) => {
                    let t = ((v - range.0) / (range.1 - range.0).max(1e-12)).clamp(0.0, 1.0);
                    [
                        (40.0 + 215.0 * t) as u8,
                        60,
                        (40.0 + 215.0 * (1.0 - t)) as u8,
                    ]
                }
                _ => part_color(v as u32),
            }
        })
        .collect()
}

fn range(values: &Scalars) -> (f64, f64) {
    (0..values.len())
        .filter_map(|i| values.get_f64(i))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        })
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let source = args.source.load()?;
    let attrs = read_attributes(args.attributes.as_deref(), &source.template)?;
    let (template, deformed, index) = (&source.template, &source.points, &source.index);
    let mut result = PointCloud::from_positions(deformed.clone());
    let mut moved = Vec::new();
    for (name, values) in &attrs {
        let v = by_correspondence(values, index).with_context(|| format!("attribute {name:?}"))?;
        result.set_property(name, v.clone())?;
        moved.push((name.clone(), v));
    }
    // As int, the signed type every PLY reader keeps (indices fit: the template is read
    // into memory).
    result.set_property(
        "template_index",
        Scalars::I32(index.iter().map(|&i| i as i32).collect()),
    )?;
    let (output, values): (PointCloud, Vec<Scalars>) = match &args.onto {
        Some(path) => {
            let target = read_mesh(path)?.vertices.positions;
            let mut cloud = PointCloud::from_positions(target.clone());
            let mut values = Vec::new();
            for (name, v) in &moved {
                let t = by_nearest(v, deformed, &target)?;
                cloud.set_property(name, t.clone())?;
                values.push(t);
            }
            (cloud, values)
        }
        None => (result, moved.iter().map(|(_, v)| v.clone()).collect()),
    };
    write_ply_cloud(&args.out, &output, Encoding::BinaryLittleEndian)?;
    if let Some(path) = &args.npy {
        let (n, data) = match &values[0] {
            Scalars::F32(v) => (v.len(), NpyData::F32(v.clone())),
            Scalars::F64(v) => (v.len(), NpyData::F64(v.clone())),
            Scalars::I32(v) => (v.len(), NpyData::I32(v.clone())),
            Scalars::U32(v) => (v.len(), NpyData::U32(v.clone())),
            Scalars::U8(v) => (v.len(), NpyData::U8(v.clone())),
        };
        write_npy(path, &NpyArray::new(vec![n], data)?)?;
    }
    if let Some(path) = &args.render {
        let camera = orbit_camera(30.0, 25.0, 2.0, Intrinsics::from_fov(40.0, 320, 320)?)?;
        let r = range(&attrs[0].1);
        let tiles = [
            splat_colors(
                &template.positions,
                &colors(&attrs[0].1, r),
                &camera,
                0.012,
                [255; 3],
            )?,
            splat_colors(
                &output.positions,
                &colors(&values[0], r),
                &camera,
                0.012,
                [255; 3],
            )?,
        ];
        godeform_core::io::image::write_rgb(path, &crate::outputs::side_by_side(&tiles))?;
    }
    let kps = match &args.keypoints {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read", path.display()))?;
            let map: std::collections::BTreeMap<String, [f32; 3]> = serde_json::from_str(&text)
                .with_context(|| {
                    format!("{}: expected {{\"name\": [x, y, z], ...}}", path.display())
                })?;
            let named: Vec<(String, Vec3)> = map
                .into_iter()
                .map(|(k, v)| (k, Vec3::from_array(v)))
                .collect();
            keypoints(&named, &template.positions, &source.in_template_order())?
        }
        None => Vec::new(),
    };
    match args.format {
        Format::Json => {
            let kp: Vec<_> = kps
                .iter()
                .map(|(n, i, p)| json!({"name": n, "template_point": i, "position": p.to_array()}))
                .collect();
            let names: Vec<&str> = attrs.iter().map(|(n, _)| n.as_str()).collect();
            outln!(
                "{}",
                json!({"out": args.out, "points": output.len(), "attributes": names, "keypoints": kp})
            );
        }
        Format::Text => {
            for (n, i, p) in &kps {
                outln!(
                    "keypoint {n}: template point {i} -> {:.4} {:.4} {:.4}",
                    p.x,
                    p.y,
                    p.z
                );
            }
            outln!(
                "wrote {} ({} points, attributes {})",
                args.out.display(),
                output.len(),
                attrs
                    .iter()
                    .map(|(n, _)| n.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    Ok(())
}
