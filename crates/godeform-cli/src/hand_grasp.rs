//! `godeform grasp --hand shadow`: a multi-fingered grasp synthesised on a deformed
//! shape to touch its contact map (`godeform_core::hand::grasp`), written for a robot
//! (JSON: wrist pose in the object and the camera, joints by name, closing targets) and
//! for a person (the posed hand as a mesh beside the shape, a picture).
//!
//! The object comes either as `--shape` (points with normals and their contact values)
//! or as a template and its deformation (`--template` with `--deformed` or `--image`),
//! the contact map given on the template and carried by the correspondence.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use glam::{DMat4, DQuat, DVec3, Vec3};
use godeform_core::TriMesh;
use godeform_core::geometry::cloud::{PointCloud, Scalars};
use godeform_core::geometry::mesh_deform::{BoundMesh, MeshDeformOptions};
use godeform_core::hand::{Configuration, GraspOptions, Hand, HandGrasp, Object, read_hand};
use godeform_core::io::ply::read_ply;
use godeform_core::io::read_mesh;
use godeform_core::render::camera::{Intrinsics, orbit_camera};
use godeform_core::render::splat_colors;
use serde_json::json;

use crate::Format;
use crate::deform::read_pose;
use crate::outputs::labelled_row;
use crate::transfer::{Source, read_attributes};

/// The hand-grasp arguments of `godeform grasp`.
#[derive(clap::Args)]
pub struct HandArgs {
    /// Synthesise a grasp for this hand: `shadow` (the Shadow Hand, assets/hands/shadow)
    /// or an MJCF file.
    #[arg(long)]
    pub hand: Option<String>,
    /// The contact map: a .npy of one value per point (per template point with
    /// --template, per --shape point with --shape), or a PLY whose `contact` property (or
    /// only extra property) holds it. Default: the --shape's own `contact` property.
    #[arg(long, requires = "hand", conflicts_with = "contact_part")]
    contacts: Option<PathBuf>,
    /// The contact map as one of the template's parts (its `parts.json` names, e.g.
    /// `outside` of a mug, `body` of a bottle): 1 on that part's points, 0 elsewhere.
    /// With --template a dataset shape folder whose points carry part labels.
    #[arg(long, requires = "hand", conflicts_with = "shape", value_name = "PART")]
    contact_part: Option<String>,
    /// The object as points with outward normals (a PLY with nx ny nz), instead of a
    /// template and its deformation.
    #[arg(long, requires = "hand", conflicts_with_all = ["template", "deformed", "image"])]
    shape: Option<PathBuf>,
    /// The object's bounding-box diagonal in metres: the shape is scaled to it (a
    /// canonical shape has diagonal 1).
    #[arg(long, requires = "hand", value_name = "METRES")]
    object_size: Option<f64>,
    /// Independent starts of the search; the best is kept.
    #[arg(long, default_value_t = 16, requires = "hand")]
    starts: usize,
    /// Iterations per start, at most.
    #[arg(long, default_value_t = 200, requires = "hand")]
    iterations: usize,
    /// Seed of the starts (the same seed, the same grasp).
    #[arg(long, default_value_t = 0, requires = "hand")]
    seed: u64,
    /// Coulomb friction of the fingertips, for the force-closure test.
    #[arg(long, default_value_t = 0.5, requires = "hand")]
    friction: f64,
    /// The object's surface, to which the hand's penetration is measured: with --shape,
    /// the shape's mesh (its frame and units); with --template, the template's mesh,
    /// moved with its points. Default with --template: a shape folder's mesh.ply, or the
    /// template file itself when it has faces; without a mesh, the tangent planes of the
    /// points stand in for the surface.
    #[arg(long, requires = "hand", value_name = "MESH")]
    mesh: Option<PathBuf>,
    /// The posed hand as a mesh (.ply, .obj or .glb), in the shape's frame and units so
    /// that it overlays the shape file.
    #[arg(long, requires = "hand")]
    hand_mesh: Option<PathBuf>,
}

/// The hand named `name`: `shadow` under assets/ (of the current directory, else of the
/// source tree), or an MJCF file.
fn hand_file(name: &str) -> PathBuf {
    if name != "shadow" {
        return PathBuf::from(name);
    }
    let local = PathBuf::from("assets/hands/shadow/hand.xml");
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/hands/shadow/hand.xml");
    if local.is_file() { local } else { built }
}

/// The object to grasp, in its file's frame and units.
struct Shape {
    points: Vec<Vec3>,
    normals: Vec<Vec3>,
    contact: Vec<f64>,
    /// Its surface, when known.
    mesh: Option<TriMesh>,
    /// Seconds of each stage that made it, in order: `read` (a --shape), or `deform`
    /// (the template read and deformed) and `transfer` (the contact map, normals and
    /// mesh carried onto the deformation).
    stages: Vec<(&'static str, f64)>,
}

/// A mesh file with faces, or an error naming it.
fn read_surface(path: &Path) -> Result<TriMesh> {
    let mesh = read_mesh(path)?;
    if mesh.faces.is_empty() {
        bail!("--mesh {}: has no faces", path.display());
    }
    Ok(mesh)
}

/// The template's own mesh when it has one: a shape folder's mesh.ply, or the template
/// file when it has faces.
fn template_surface(template: &Path) -> Result<Option<TriMesh>> {
    let path = if template.is_dir() {
        template.join("mesh.ply")
    } else {
        template.to_path_buf()
    };
    if !path.is_file() || path.extension().is_some_and(|e| e == "safetensors") {
        return Ok(None);
    }
    let mesh = read_mesh(&path)?;
    Ok((!mesh.faces.is_empty()).then_some(mesh))
}

/// The contact values among `attrs` (the one named `contact`, or the only one).
fn contact_values(attrs: Vec<(String, Scalars)>, from: &str) -> Result<Vec<f64>> {
    let names: Vec<String> = attrs.iter().map(|(n, _)| n.clone()).collect();
    let chosen = match attrs.iter().position(|(n, _)| n == "contact") {
        Some(i) => Some(i),
        None if attrs.len() == 1 => Some(0),
        None => None,
    };
    let Some(i) = chosen else {
        bail!("{from}: no `contact` property among {names:?}; give the map as --contacts map.npy");
    };
    let values = &attrs[i].1;
    Ok((0..values.len())
        .map(|j| values.get_f64(j).unwrap_or(f64::NAN))
        .collect())
}

/// The contact map that is 1 on the template's points of part `part`, 0 elsewhere.
fn part_contact(source: &Source, template: &PointCloud, part: &str) -> Result<Vec<f64>> {
    let folder = source
        .template_path()
        .filter(|p| p.is_dir())
        .with_context(|| {
            format!("--contact-part {part}: the template must be a dataset shape folder with part labels (points.ply's `part`, parts.json)")
        })?;
    let Some(names) = godeform_core::data::dataset::point_parts(folder, template)? else {
        bail!(
            "--contact-part {part}: {} has no part labels (points.ply's `part` and parts.json)",
            folder.display()
        );
    };
    if !names.iter().any(|n| n == part) {
        let mut known: Vec<&str> = names.iter().map(String::as_str).collect();
        known.sort_unstable();
        known.dedup();
        bail!(
            "--contact-part {part}: {} has no such part; its parts are {known:?}",
            folder.display()
        );
    }
    Ok(names
        .iter()
        .map(|n| f64::from(u8::from(n == part)))
        .collect())
}

/// A cloud's normals, or an error saying where they are missing.
fn normals_of(cloud: &PointCloud, what: &str) -> Result<Vec<Vec3>> {
    cloud.normals.clone().with_context(|| {
        format!("{what} has no normals (nx ny nz): the grasp needs the object's outward normals")
    })
}

impl HandArgs {
    /// Reads the object: the --shape, or the template's deformation with its map carried.
    fn shape(&self, source: &Source) -> Result<Shape> {
        let started = Instant::now();
        if let Some(path) = &self.shape {
            let cloud = read_ply(path)?.vertices;
            let normals = normals_of(&cloud, &path.display().to_string())?;
            let attrs = read_attributes(self.contacts.as_deref(), &cloud)
                .with_context(|| format!("the contact map of {}", path.display()))?;
            let from = self.contacts.as_deref().unwrap_or(path);
            return Ok(Shape {
                contact: contact_values(attrs, &from.display().to_string())?,
                points: cloud.positions,
                normals,
                mesh: self.mesh.as_deref().map(read_surface).transpose()?,
                stages: vec![("read", started.elapsed().as_secs_f64())],
            });
        }
        // The map's source, checked before the deformation runs.
        let map = match (&self.contacts, &self.contact_part) {
            (Some(file), _) => Ok(file),
            (None, Some(part)) => Err(part),
            (None, None) => bail!(
                "--hand with a template: give the template's contact map as --contacts (a .npy of one value per template point) or --contact-part PART"
            ),
        };
        let deformed = source.load()?;
        let deform_s = started.elapsed().as_secs_f64();
        let transferred = Instant::now();
        let template = &deformed.template;
        let contact = match map {
            Ok(file) => contact_values(
                read_attributes(Some(file), template)?,
                &file.display().to_string(),
            )?,
            Err(part) => part_contact(source, template, part)?,
        };
        let like = normals_of(template, "the template")?;
        let points = deformed.in_template_order();
        // The template's normals, re-estimated on the deformed surface.
        let normals = godeform_core::grasp::normals_at(&points, &points, &like, 16)?;
        let surface = match (&self.mesh, source.template_path()) {
            (Some(path), _) => Some((read_surface(path)?, path.clone())),
            (None, Some(t)) => template_surface(t)?.map(|m| (m, t.to_path_buf())),
            (None, None) => None,
        };
        // The template's mesh moved with its points.
        let mesh = match surface {
            Some((mesh, path)) => {
                let bound =
                    BoundMesh::bind(&mesh, &template.positions, MeshDeformOptions::default())
                        .with_context(|| format!("the template mesh {}", path.display()))?;
                Some(bound.deform(&points)?.mesh)
            }
            None => None,
        };
        Ok(Shape {
            points,
            normals,
            contact,
            mesh,
            stages: vec![
                ("deform", deform_s),
                ("transfer", transferred.elapsed().as_secs_f64()),
            ],
        })
    }
}

/// The bounding-box diagonal of `points`.
fn diagonal(points: &[Vec3]) -> f32 {
    let (lo, hi) = points.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    (hi - lo).length()
}

fn matrix_rows(m: DMat4) -> Vec<[f64; 4]> {
    let t = m.transpose().to_cols_array_2d();
    t.to_vec()
}

/// The grasp as JSON for a planner.
fn grasp_json(
    hand: &Hand,
    g: &HandGrasp,
    scale: f64,
    in_camera: Option<DMat4>,
    hand_path: &Path,
) -> serde_json::Value {
    let named = |q: &[f64]| -> serde_json::Map<String, serde_json::Value> {
        hand.joints
            .iter()
            .zip(q)
            .map(|(j, v)| (j.name.clone(), json!(v)))
            .collect()
    };
    json!({
        "hand": hand_path,
        "units": "metres",
        "scale": scale,
        "object_from_hand": matrix_rows(g.configuration.root.to_matrix()),
        "camera_from_hand": in_camera.map(matrix_rows),
        "joints": named(&g.configuration.q),
        "close": named(&g.close),
        "force_closure": g.force_closure(),
        "epsilon": g.quality.map(|q| q.epsilon.epsilon),
        "penetration": g.penetration,
        "self_penetration": g.self_penetration,
        "agreement": g.agreement,
        "contacts": g.contacts.iter().map(|f| json!({
            "body": hand.bodies[f.body].name, "position": f.position.to_array(),
            "distance": f.distance, "contact": f.contact, "touches": f.touches,
        })).collect::<Vec<_>>(),
        "energy": g.terms.named().into_iter().chain([("total", g.terms.total())])
            .map(|(k, v)| (k.to_owned(), json!(v))).collect::<serde_json::Map<_, _>>(),
        "start": g.start,
        "iterations": g.iterations,
    })
}

/// Contact values as colours: blue (none) to red (the largest).
fn contact_colors(contact: &[f64]) -> Vec<[u8; 3]> {
    let top = contact.iter().copied().fold(0.0, f64::max).max(1e-12);
    contact
        .iter()
        .map(|&c| {
            let t = (c / top).clamp(0.0, 1.0);
            [
                (40.0 + 215.0 * t) as u8,
                60,
                (40.0 + 215.0 * (1.0 - t)) as u8,
            ]
        })
        .collect()
}

/// Colour of the hand in the picture.
const HAND_COLOR: [u8; 3] = [150, 150, 160];

/// Two views of the object (coloured by contact) and the hand, in units of the object's
/// diagonal about its box centre.
fn picture(hand: &Hand, shape: &Shape, c: &Configuration, scale: f64, path: &Path) -> Result<()> {
    let k = hand.forward(c)?;
    let diag = f64::from(diagonal(&shape.points));
    let centre = shape.points.iter().fold(Vec3::ZERO, |s, p| s + *p) / shape.points.len() as f32;
    let mut points: Vec<Vec3> = shape
        .points
        .iter()
        .map(|p| (*p - centre) / diag as f32)
        .collect();
    let mut colors = contact_colors(&shape.contact);
    for s in hand.surface_points(0.003)? {
        let x = k.point(s.body, s.local) / scale;
        points.push((x.as_vec3() - centre) / diag as f32);
        colors.push(HAND_COLOR);
    }
    let mut tiles = Vec::new();
    for (label, azimuth) in [("front (red: contact)", 30.0), ("side", 120.0)] {
        let camera = orbit_camera(azimuth, 25.0, 2.5, Intrinsics::from_fov(40.0, 320, 320)?)?;
        tiles.push((
            label,
            splat_colors(&points, &colors, &camera, 0.008, [255; 3])?,
        ));
    }
    godeform_core::io::image::write_rgb(path, &labelled_row(&tiles))?;
    Ok(())
}

/// Runs the hand mode of `godeform grasp`.
pub fn run(
    args: &HandArgs,
    name: &str,
    source: &Source,
    out: &Path,
    pose: Option<&Path>,
    render: Option<&Path>,
    format: Format,
) -> Result<()> {
    let started = Instant::now();
    let path = hand_file(name);
    let hand = read_hand(&path).with_context(|| format!("--hand {name}"))?;
    let hand_s = started.elapsed().as_secs_f64();
    let Some(size) = args.object_size else {
        bail!(
            "--hand needs --object-size METRES, the object's bounding-box diagonal in metres (the hand is in metres, a canonical shape has diagonal 1)"
        );
    };
    if !(size > 0.0 && size.is_finite()) {
        bail!("--object-size {size}: must be a positive length in metres");
    }
    let pose = pose.map(read_pose).transpose()?;
    let shape = args.shape(source)?;
    if shape.points.len() != shape.contact.len() {
        bail!(
            "the contact map has {} values for {} points",
            shape.contact.len(),
            shape.points.len()
        );
    }
    let diag = diagonal(&shape.points);
    if !(diag > 0.0) {
        bail!("the shape has no extent: all its points coincide");
    }
    let scale = size / f64::from(diag);
    let metres: Vec<DVec3> = shape.points.iter().map(|p| p.as_dvec3() * scale).collect();
    let normals: Vec<DVec3> = shape.normals.iter().map(|n| n.as_dvec3()).collect();
    let mut object = Object::new(&metres, &normals, &shape.contact)?;
    if let Some(mesh) = &shape.mesh {
        let vertices: Vec<DVec3> = mesh
            .positions()
            .iter()
            .map(|p| p.as_dvec3() * scale)
            .collect();
        object = object.with_mesh(&vertices, &mesh.faces)?;
    }
    let options = GraspOptions {
        starts: args.starts,
        iterations: args.iterations,
        seed: args.seed,
        friction: args.friction,
        ..GraspOptions::default()
    };
    let searched = Instant::now();
    let g = hand.grasp(&object, &options)?;
    let grasp_s = searched.elapsed().as_secs_f64();
    let in_camera = pose.as_ref().map(|p| {
        let r = p.camera_from_object.rotation.as_dmat3();
        let t = p.camera_from_object.translation.as_dvec3() * scale;
        DMat4::from_rotation_translation(DQuat::from_mat3(&r).normalize(), t)
            * g.configuration.root.to_matrix()
    });
    let mut doc = grasp_json(&hand, &g, scale, in_camera, &path);
    doc["penetration_to"] = json!(if shape.mesh.is_some() {
        "mesh"
    } else {
        "points"
    });
    // Each stage's seconds and their total.
    let mut stages = vec![("hand", hand_s)];
    stages.extend(shape.stages.iter().copied());
    stages.push(("search", grasp_s));
    let total: f64 = stages.iter().map(|(_, t)| t).sum();
    let mut seconds: serde_json::Map<_, _> = stages
        .iter()
        .map(|(k, t)| ((*k).to_owned(), json!(t)))
        .collect();
    seconds.insert("total".to_owned(), json!(total));
    doc["seconds"] = seconds.into();
    godeform_core::io::write_atomically(out, serde_json::to_string_pretty(&doc)?.as_bytes())?;
    if let Some(mesh_path) = &args.hand_mesh {
        let k = hand.forward(&g.configuration)?;
        godeform_core::io::write_mesh(mesh_path, &hand.posed_mesh(&k, 1.0 / scale))?;
    }
    if let Some(path) = render {
        picture(&hand, &shape, &g.configuration, scale, path)?;
    }
    match format {
        Format::Json => outln!("{}", json!({"out": out, "grasp": doc})),
        Format::Text => {
            let touching = g.contacts.iter().filter(|f| f.touches).count();
            outln!(
                "{} of {} contact points (fingertips, palm) touch; force closure {}, epsilon {:.4}; penetration {:.1} mm; contact agreement {:.2}",
                touching,
                g.contacts.len(),
                if g.force_closure() { "yes" } else { "no" },
                g.quality.map_or(0.0, |q| q.epsilon.epsilon),
                g.penetration * 1e3,
                g.agreement
            );
            let times: Vec<String> = stages
                .iter()
                .map(|(k, t)| format!("{k} {t:.2} s"))
                .collect();
            outln!(
                "{} starts searched; {} (total {total:.2} s)",
                options.starts,
                times.join(", ")
            );
            outln!("wrote {}", out.display());
        }
    }
    Ok(())
}
