//! `godeform grasp --grasp g.json --template t.ply --image x.png`: a grasp given on the
//! template moved onto the target through the deformation's correspondence, with its
//! force closure and Ferrari-Canny quality before and after, written for a planner
//! (grasp JSON) and for a person (PNG, MCAP scene with contact arrows). With `--hand`,
//! a multi-fingered grasp synthesised instead (`crate::hand_grasp`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use godeform_core::Vec3;
use godeform_core::grasp::{Grasp, Quality, WrenchFrame, quality, transfer};
use godeform_core::io::grasp_json::{grasp_to_json, read_grasp};
use godeform_core::io::image::read_rgb;
use godeform_core::io::read_mesh;
use godeform_core::render::camera::{Camera, Intrinsics, orbit_camera};
use godeform_core::render::{Image, splat_colors};
use serde_json::json;

use crate::Format;
use crate::deform::read_pose;
use crate::outputs::{correspondence_colors, labelled_panel, overlay};
use crate::recording::{Recording, wall_clock_ns};
use crate::transfer::Source;

/// Arguments of `godeform grasp`.
#[derive(clap::Args)]
pub struct Args {
    /// The grasp on the template (JSON: friction, contacts with position and inward
    /// normal; see docs/GRASPS.md).
    #[arg(long, required_unless_present = "hand", conflicts_with = "hand")]
    grasp: Option<PathBuf>,
    #[command(flatten)]
    source: Source,
    #[command(flatten)]
    hand: crate::hand_grasp::HandArgs,
    /// A target cloud or mesh (its vertices): the transferred contacts' normals are
    /// estimated on it instead of on the deformed template.
    #[arg(long, conflicts_with = "hand")]
    onto: Option<PathBuf>,
    /// Neighbours of the plane fitted for a contact normal.
    #[arg(long, default_value_t = 16)]
    neighbors: usize,
    /// The transferred grasp (grasp JSON, for a planner); with --hand, the hand's
    /// configuration (docs/GRASPS.md).
    #[arg(long, default_value = "grasp.json")]
    out: PathBuf,
    /// The object's pose in a camera (the JSON of `godeform deform --pose-out`): the
    /// transferred grasp is also written in that camera's frame, to --out-camera; with
    /// the camera's intrinsics in it, --render adds the result seen from that camera
    /// (over the --image) and --mcap the camera and image, so Foxglove shows the object
    /// and its contacts over the image. With --hand, the wrist pose in the camera is
    /// written too (`camera_from_hand`).
    #[arg(long)]
    pose: Option<PathBuf>,
    /// Where the grasp in the camera frame goes (with --pose) [default: the --out name
    /// with `.camera.json`].
    #[arg(long, requires = "pose", conflicts_with = "hand")]
    out_camera: Option<PathBuf>,
    /// Also a PNG: the grasp on the template and on the deformed shape (with --hand, the
    /// hand on the object from two sides).
    #[arg(long)]
    render: Option<PathBuf>,
    /// Also an MCAP scene for Foxglove: both clouds and the contacts as arrows.
    #[arg(long, conflicts_with = "hand")]
    mcap: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// Length of the drawn contact arrows (canonical units).
const ARROW: f32 = 0.12;
/// Colour of the contacts and their arrows.
const CONTACT_COLOR: [u8; 3] = [220, 30, 30];

fn quality_json(q: &Quality) -> serde_json::Value {
    json!({
        "force_closure": q.closure.force_closure, "rank": q.closure.rank,
        "margin": q.closure.margin, "epsilon": q.epsilon.epsilon,
        "weakest_direction": q.epsilon.direction,
    })
}

fn describe(q: &Quality) -> String {
    format!(
        "force closure {} (rank {}, margin {}), epsilon {:.4}",
        if q.closure.force_closure { "yes" } else { "no" },
        q.closure.rank,
        q.closure
            .margin
            .map_or("none".to_owned(), |m| format!("{m:.4}")),
        q.epsilon.epsilon
    )
}

/// Paints a disc of `radius` pixels (clipped to the image).
fn disc(image: &mut Image<[u8; 3]>, at: glam::Vec2, radius: i64, color: [u8; 3]) {
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            let (x, y) = (at.x as i64 + dx, at.y as i64 + dy);
            if dx * dx + dy * dy <= radius * radius
                && x >= 0
                && y >= 0
                && (x as u32) < image.width
                && (y as u32) < image.height
            {
                image.pixels[y as usize * image.width as usize + x as usize] = color;
            }
        }
    }
}

/// The points coloured by correspondence, each contact a dot with an arrow pointing in;
/// over `photo` (the camera's image) when given.
fn tile(
    points: &[Vec3],
    colors: &[[u8; 3]],
    grasp: &Grasp,
    camera: &Camera,
    photo: Option<&Image<[u8; 3]>>,
) -> Result<Image<[u8; 3]>> {
    let mut image = match photo {
        Some(photo) => overlay(photo, points, colors, camera)?,
        None => splat_colors(points, colors, camera, 0.012, [255; 3])?,
    };
    for c in &grasp.contacts {
        let (Some(tip), Some(tail)) = (
            camera.project(c.position),
            camera.project(c.position - ARROW * c.normal),
        ) else {
            continue;
        };
        let steps = (tip.pixel - tail.pixel).abs().max_element().ceil().max(1.0) as usize;
        for s in 0..=steps {
            let p = tail.pixel + (tip.pixel - tail.pixel) * (s as f32 / steps as f32);
            disc(&mut image, p, 1, CONTACT_COLOR);
        }
        disc(&mut image, tip.pixel, 4, CONTACT_COLOR);
    }
    Ok(image)
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let grasp_path = match (&args.grasp, &args.hand.hand) {
        (_, Some(name)) => {
            return crate::hand_grasp::run(
                &args.hand,
                name,
                &args.source,
                &args.out,
                args.pose.as_deref(),
                args.render.as_deref(),
                args.format,
            );
        }
        (Some(path), None) => path,
        (None, None) => anyhow::bail!("give --grasp g.json, or --hand shadow to synthesise one"),
    };
    let grasp = read_grasp(grasp_path)?;
    let source = args.source.load()?;
    let deformed = source.in_template_order();
    let template = &source.template.positions;
    let surface = match &args.onto {
        Some(path) => read_mesh(path)?.vertices.positions,
        None => deformed.clone(),
    };
    let moved = transfer(&grasp, template, &deformed, &surface, args.neighbors)?;
    let before = quality(&grasp, &WrenchFrame::for_grasp(&grasp, template)?)
        .context("quality on the template")?;
    let after = quality(&moved, &WrenchFrame::for_grasp(&moved, &surface)?)
        .context("quality on the target")?;
    // The pose (and the image it is drawn over) are read before anything is written, so
    // a bad one leaves no output.
    let pose = args.pose.as_deref().map(read_pose).transpose()?;
    let in_camera = pose.as_ref().map(|p| {
        let out = args
            .out_camera
            .clone()
            .unwrap_or_else(|| args.out.with_extension("camera.json"));
        (out, moved.moved_by(&p.camera_from_object))
    });
    let seen_by = pose.and_then(|p| p.camera);
    let photo = match (&seen_by, args.source.image()) {
        (Some(_), Some(path)) => Some(read_rgb(path)?),
        _ => None,
    };
    godeform_core::io::write_atomically(&args.out, grasp_to_json(&moved)?.as_bytes())?;
    if let Some((out, grasp)) = &in_camera {
        godeform_core::io::write_atomically(out, grasp_to_json(grasp)?.as_bytes())?;
    }
    let colors = correspondence_colors(template)?;
    if let Some(path) = &args.render {
        let camera = orbit_camera(30.0, 25.0, 2.0, Intrinsics::from_fov(40.0, 320, 320)?)?;
        let mut tiles = vec![
            ("template", tile(template, &colors, &grasp, &camera, None)?),
            ("result", tile(&deformed, &colors, &moved, &camera, None)?),
        ];
        if let Some(seen_by) = &seen_by {
            let drawn = tile(&deformed, &colors, &moved, seen_by, photo.as_ref())
                .context("--render: the result from the pose's camera")?;
            tiles.push(("in the camera", drawn));
        }
        godeform_core::io::image::write_rgb(path, &labelled_panel(&tiles)?)?;
    }
    if let Some(path) = &args.mcap {
        let mut rec = Recording::create(path)?;
        let now = wall_clock_ns();
        // With the pose's camera, Foxglove shows the object over the image (/tf).
        if let Some(seen_by) = &seen_by {
            if let Some(photo) = &photo {
                rec.image("/target/image", now, photo)?;
            }
            rec.camera("/target/calibration", now, seen_by)?;
        }
        rec.points("/template", now, template, &colors)?;
        rec.points("/deformed", now, &deformed, &colors)?;
        let arrows = |g: &Grasp| -> Vec<(Vec3, Vec3)> {
            g.contacts.iter().map(|c| (c.position, c.normal)).collect()
        };
        rec.arrows(
            "/template/grasp",
            now,
            &arrows(&grasp),
            ARROW,
            CONTACT_COLOR,
        )?;
        rec.arrows(
            "/deformed/grasp",
            now,
            &arrows(&moved),
            ARROW,
            CONTACT_COLOR,
        )?;
        rec.finish()?;
    }
    match args.format {
        Format::Json => outln!(
            "{}",
            json!({
                "out": args.out, "grasp": serde_json::from_str::<serde_json::Value>(&grasp_to_json(&moved)?)?,
                "out_camera": in_camera.as_ref().map(|(p, _)| p),
                "before": quality_json(&before), "after": quality_json(&after),
            })
        ),
        Format::Text => {
            for (i, (a, b)) in grasp.contacts.iter().zip(&moved.contacts).enumerate() {
                outln!(
                    "contact {i}: ({:.3}, {:.3}, {:.3}) -> ({:.3}, {:.3}, {:.3}), normal ({:.2}, {:.2}, {:.2})",
                    a.position.x,
                    a.position.y,
                    a.position.z,
                    b.position.x,
                    b.position.y,
                    b.position.z,
                    b.normal.x,
                    b.normal.y,
                    b.normal.z
                );
            }
            outln!("on the template: {}", describe(&before));
            outln!("on the target:   {}", describe(&after));
            outln!("wrote {}", args.out.display());
            if let Some((p, _)) = &in_camera {
                outln!("wrote {} (the grasp in the camera frame)", p.display());
            }
        }
    }
    Ok(())
}
