//! What every deformation command writes (`fit` now, `deform` with the model): the
//! deformed points as PLY, a PNG panel, and an MCAP recording for Foxglove.

use std::path::Path;

use anyhow::{Context, Result, bail};
use godeform_core::TriMesh;
use godeform_core::Vec3;
use godeform_core::geometry::cloud::{PointCloud, Scalars};
use godeform_core::geometry::frame::Aabb;
use godeform_core::geometry::mesh_deform::BoundMesh;
use godeform_core::io::ply::{Encoding, write_ply};
use godeform_core::render::camera::{Camera, Intrinsics, TEMPLATE_FOV_DEGREES, orbit_camera};
use godeform_core::render::{
    FaceColors, Image, RenderOptions, render_mesh, splat_colors, splat_points,
};

use crate::caption::{correspondence_legend, labelled};
use crate::recording::{Recording, wall_clock_ns};

/// World radius of the disks points are drawn with (canonical units).
const SPLAT_RADIUS: f32 = 0.012;
/// Colour of the ground truth in pictures.
const TRUTH_COLOR: [u8; 3] = [150, 150, 150];
/// Background of pictures.
const BACKGROUND: [u8; 3] = [255, 255, 255];

/// A deformation and what is known around it.
pub struct Deformation<'a> {
    /// The template points.
    pub template: &'a [Vec3],
    /// The deformed points, `deformed[i]` the image of `template[i]`.
    pub deformed: &'a [Vec3],
    /// The target's camera.
    pub camera: &'a Camera,
    /// The target image, when there is one.
    pub image: Option<&'a Image<[u8; 3]>>,
    /// Ground-truth target points, when known.
    pub truth: Option<&'a [Vec3]>,
    /// Whether `camera` is the image's own camera at the object's estimated pose: the
    /// panel then also draws the result over the image.
    pub overlay: bool,
    /// The deformed template mesh with its correspondence colours, when there is one
    /// ([`deformed_surface`]).
    pub mesh: Option<&'a TriMesh>,
}

/// How much of the overlaid result shows over the image.
const OVERLAY_OPACITY: f32 = 0.6;

/// A colour per template point from its position in the template's bounding box, the
/// same on the template and on its deformation, so correspondences show as colours.
pub fn correspondence_colors(template: &[Vec3]) -> Result<Vec<[u8; 3]>> {
    correspondence_colors_in(template, template)
}

/// The colours of [`correspondence_colors`] for `points` at rest (the template mesh's
/// vertices), in the bounding box of the template's points `template`.
pub fn correspondence_colors_in(template: &[Vec3], points: &[Vec3]) -> Result<Vec<[u8; 3]>> {
    let b = Aabb::of(template).context("template points")?;
    let size = (b.max - b.min).max(Vec3::splat(1e-9));
    Ok(points
        .iter()
        .map(|&p| {
            let t = (p - b.min) / size;
            [t.x, t.y, t.z].map(channel)
        })
        .collect())
}

/// A correspondence colour channel at `t` in [0, 1] of the box's extent: 40 to 240.
fn channel(t: f32) -> u8 {
    (40.0 + 200.0 * t.clamp(0.0, 1.0)) as u8
}

/// Writes the deformed points with, per point, the displacement from the template
/// (`dx, dy, dz`, float), the template index (`template_index`, int: the signed
/// type every PLY reader keeps, Open3D's tensor reader included) and the
/// correspondence colour (`red, green, blue`, [`correspondence_colors`], so that a plain
/// viewer shows the correspondence), binary PLY. The index is the point's in the
/// template file: `source_index` (when the network kept a subset of a larger cloud) or
/// else the point's own.
pub fn write_deformation_ply(
    path: &Path,
    template: &[Vec3],
    deformed: &[Vec3],
    source_index: Option<&[u32]>,
) -> Result<()> {
    let mut cloud = PointCloud::from_positions(deformed.to_vec());
    cloud.colors = Some(correspondence_colors(template)?);
    for (axis, name) in ["dx", "dy", "dz"].iter().enumerate() {
        let values = deformed
            .iter()
            .zip(template)
            .map(|(d, t)| (*d - *t)[axis])
            .collect();
        cloud.set_property(name, Scalars::F32(values))?;
    }
    let index = match source_index {
        Some(index) => template_index(index)?,
        None => template_index(&(0..deformed.len() as u32).collect::<Vec<_>>())?,
    };
    cloud.set_property("template_index", index)?;
    write_ply(
        path,
        &TriMesh {
            vertices: cloud,
            faces: Vec::new(),
        },
        Encoding::BinaryLittleEndian,
    )?;
    Ok(())
}

/// The template mesh moved through `deformed` (the images of the template's points
/// `template`), each vertex coloured by its rest position as [`correspondence_colors`]
/// colours the points.
pub fn deformed_surface(
    surface: &BoundMesh,
    template: &[Vec3],
    deformed: &[Vec3],
) -> Result<TriMesh> {
    let mut mesh = surface
        .deform(deformed)
        .context("deforming the template mesh")?
        .mesh;
    mesh.vertices.colors = Some(correspondence_colors_in(
        template,
        surface.mesh().positions(),
    )?);
    Ok(mesh)
}

/// `mesh` drawn from `camera`, each face in the mean colour of its vertices.
fn mesh_tile(mesh: &TriMesh, camera: &Camera) -> Result<Image<[u8; 3]>> {
    let colors = mesh.vertices.colors.as_deref().unwrap_or_default();
    let faces: Vec<[u8; 3]> = mesh
        .faces
        .iter()
        .map(|f| {
            let sum = f.iter().fold([0u32; 3], |acc, &v| {
                let c = colors.get(v as usize).copied().unwrap_or(TRUTH_COLOR);
                [0, 1, 2].map(|i| acc[i] + u32::from(c[i]))
            });
            sum.map(|x| (x / 3) as u8)
        })
        .collect();
    let options = RenderOptions {
        background: BACKGROUND,
        ..RenderOptions::default()
    };
    Ok(render_mesh(mesh, FaceColors::PerFace(&faces), camera, &options)?.rgb)
}

/// The `template_index` property of points whose template points are `index`, as int.
pub fn template_index(index: &[u32]) -> Result<Scalars> {
    let values = index
        .iter()
        .map(|&i| i32::try_from(i))
        .collect::<Result<Vec<_>, _>>();
    Ok(Scalars::I32(values.context(
        "more points than a PLY int property can index",
    )?))
}

/// A picture's tile and its label.
pub type Tile = (&'static str, Image<[u8; 3]>);

/// The panel's tiles with their labels, left to right: target image (when given),
/// template, result, the result over the image (with `overlay`), ground truth (when
/// known), all from the target camera.
pub fn tiles(d: &Deformation<'_>) -> Result<Vec<Tile>> {
    let k = d.camera.intrinsics;
    let colors = correspondence_colors(d.template)?;
    let mut tiles = Vec::new();
    if let Some(image) = d.image {
        if (image.width, image.height) != (k.width, k.height) {
            bail!(
                "the target image is {}x{} but its camera is {}x{}",
                image.width,
                image.height,
                k.width,
                k.height
            );
        }
        tiles.push(("image", image.clone()));
    }
    let draw = |points: &[Vec3]| splat_colors(points, &colors, d.camera, SPLAT_RADIUS, BACKGROUND);
    tiles.push(("template", draw(d.template)?));
    tiles.push(("result", draw(d.deformed)?));
    if let Some(mesh) = d.mesh {
        tiles.push(("mesh", mesh_tile(mesh, d.camera)?));
    }
    if let (true, Some(image)) = (d.overlay, d.image) {
        tiles.push((
            "result over image",
            overlay(image, d.deformed, &colors, d.camera)?,
        ));
    }
    if let Some(truth) = d.truth {
        let grey = vec![TRUTH_COLOR; truth.len()];
        tiles.push((
            "ground truth",
            splat_colors(truth, &grey, d.camera, SPLAT_RADIUS, BACKGROUND)?,
        ));
    }
    Ok(tiles)
}

/// `points` (coloured `colors`) drawn over `image` as seen by `camera`, blended at
/// [`OVERLAY_OPACITY`]; the image must be the camera's size.
pub fn overlay(
    image: &Image<[u8; 3]>,
    points: &[Vec3],
    colors: &[[u8; 3]],
    camera: &Camera,
) -> Result<Image<[u8; 3]>> {
    let k = camera.intrinsics;
    if (image.width, image.height) != (k.width, k.height) {
        bail!(
            "the image is {}x{} but its camera is {}x{}",
            image.width,
            image.height,
            k.width,
            k.height
        );
    }
    let drawn = splat_colors(points, colors, camera, SPLAT_RADIUS, BACKGROUND)?;
    let (covered, _) = splat_points(points, camera, SPLAT_RADIUS)?;
    let mut over = image.clone();
    for ((o, &c), &p) in over
        .pixels
        .iter_mut()
        .zip(&covered.pixels)
        .zip(&drawn.pixels)
    {
        if c {
            for (a, b) in o.iter_mut().zip(p) {
                *a = (OVERLAY_OPACITY * b as f32 + (1.0 - OVERLAY_OPACITY) * *a as f32).round()
                    as u8;
            }
        }
    }
    Ok(over)
}

/// The colour [`correspondence_colors`] gives channel `axis` at `t` of the box's extent
/// along that axis (the other channels at their middle), for the legend.
fn axis_ramp(axis: usize, t: f32) -> [u8; 3] {
    let mut c = [channel(0.5); 3];
    c[axis] = channel(t);
    c
}

/// The tiles side by side, each under its label.
pub fn labelled_row(tiles: &[(&str, Image<[u8; 3]>)]) -> Image<[u8; 3]> {
    side_by_side(&labelled(tiles))
}

/// The tiles side by side, each under its label, over the correspondence colours'
/// legend.
pub fn labelled_panel(tiles: &[(&str, Image<[u8; 3]>)]) -> Result<Image<[u8; 3]>> {
    let row = labelled_row(tiles);
    let legend = correspondence_legend(row.width, axis_ramp);
    stacked(&[row, legend])
}

/// `image` resampled to `w x h` (nearest pixel).
pub fn resized(image: &Image<[u8; 3]>, w: u32, h: u32) -> Image<[u8; 3]> {
    let pixels = (0..h * w)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            *image.get(
                (x * image.width / w).min(image.width - 1),
                (y * image.height / h).min(image.height - 1),
            )
        })
        .collect();
    Image {
        width: w,
        height: h,
        pixels,
    }
}

/// The colour of a mask's outline in pictures.
const OUTLINE: [u8; 3] = [0, 220, 0];

/// `image` with the outline of `mask` (the same size) drawn over it: the mask's pixels
/// within `max(1, width / 256)` pixels of one outside it.
pub fn with_outline(image: &Image<[u8; 3]>, mask: &Image<bool>) -> Image<[u8; 3]> {
    let (w, h) = (image.width as i64, image.height as i64);
    let r = (w / 256).max(1);
    let inside = |x: i64, y: i64| {
        (0..w).contains(&x) && (0..h).contains(&y) && mask.pixels[(y * w + x) as usize]
    };
    let mut out = image.clone();
    if (mask.width, mask.height) != (image.width, image.height) {
        return out;
    }
    for y in 0..h {
        for x in 0..w {
            let edge =
                inside(x, y) && (-r..=r).any(|dy| (-r..=r).any(|dx| !inside(x + dx, y + dy)));
            if edge {
                out.pixels[(y * w + x) as usize] = OUTLINE;
            }
        }
    }
    out
}

/// `mask` cropped and framed as [`godeform_model::isolate::isolate`] frames its image
/// with it at `fill`, so that it lies over the isolated image.
pub fn isolated_mask(mask: &Image<bool>, fill: f32) -> Result<Image<bool>> {
    let dark = Image {
        width: mask.width,
        height: mask.height,
        pixels: mask
            .pixels
            .iter()
            .map(|&m| if m { [0; 3] } else { [255; 3] })
            .collect(),
    };
    let framed = godeform_model::isolate::isolate(&dark, mask, fill)?;
    Ok(Image {
        width: framed.width,
        height: framed.height,
        pixels: framed.pixels.iter().map(|p| p[0] < 128).collect(),
    })
}

/// Images of the same width stacked top to bottom.
pub fn stacked(rows: &[Image<[u8; 3]>]) -> Result<Image<[u8; 3]>> {
    let w = rows.first().map_or(0, |r| r.width);
    if rows.iter().any(|r| r.width != w) {
        bail!("the rows of a grid must have the same width");
    }
    Ok(Image {
        width: w,
        height: rows.iter().map(|r| r.height).sum(),
        pixels: rows.iter().flat_map(|r| r.pixels.iter().copied()).collect(),
    })
}

/// Tiles of the same height side by side, left to right.
pub fn side_by_side(tiles: &[Image<[u8; 3]>]) -> Image<[u8; 3]> {
    let h = tiles.iter().map(|t| t.height).max().unwrap_or(0);
    let mut panel = Image::filled(tiles.iter().map(|t| t.width).sum(), h, BACKGROUND);
    let mut left = 0usize;
    for tile in tiles {
        let w = tile.width as usize;
        for y in 0..tile.height as usize {
            let start = y * panel.width as usize + left;
            panel.pixels[start..start + w].copy_from_slice(&tile.pixels[y * w..(y + 1) * w]);
        }
        left += w;
    }
    panel
}

/// Writes the PNG panel (see [`tiles`]); points coloured by [`correspondence_colors`].
pub fn write_panel(path: &Path, d: &Deformation<'_>) -> Result<()> {
    godeform_core::io::image::write_rgb(path, &labelled_panel(&tiles(d)?)?)?;
    Ok(())
}

/// Frames of [`write_turntable`].
const TURNTABLE_FRAMES: usize = 36;
/// Side of each turntable frame (pixels).
const TURNTABLE_SIZE: u32 = 320;
/// The turntable camera's elevation above the object (degrees).
const TURNTABLE_ELEVATION: f32 = 20.0;
/// How long each turntable frame shows (ms): a turn in 3.6 s.
const TURNTABLE_DELAY_MS: u16 = 100;

/// Writes an animated PNG (APNG) of `deformed` turning once about its up (y) axis,
/// points coloured by their template correspondence, the camera at the template rig's
/// field of view and at a distance that frames the shape's bounding sphere.
pub fn write_turntable(path: &Path, template: &[Vec3], deformed: &[Vec3]) -> Result<()> {
    let colors = correspondence_colors(template)?;
    let b = Aabb::of(deformed).context("deformed points")?;
    let centre = 0.5 * (b.min + b.max);
    let centred: Vec<Vec3> = deformed.iter().map(|&p| p - centre).collect();
    let k = Intrinsics::from_fov(TEMPLATE_FOV_DEGREES, TURNTABLE_SIZE, TURNTABLE_SIZE)?;
    // The bounding sphere fills the view's height with a little margin.
    let radius = 0.5 * (b.max - b.min).length().max(1e-6);
    let distance = 1.1 * radius / (0.5 * TEMPLATE_FOV_DEGREES.to_radians()).sin();
    // Disks as large against the shape as the panels' against a canonical shape (whose
    // bounding sphere has radius 0.5).
    let splat = SPLAT_RADIUS * radius / 0.5;
    let frames = (0..TURNTABLE_FRAMES)
        .map(|i| {
            let azimuth = i as f32 * 360.0 / TURNTABLE_FRAMES as f32;
            let camera = orbit_camera(azimuth, TURNTABLE_ELEVATION, distance, k)?;
            Ok(splat_colors(&centred, &colors, &camera, splat, BACKGROUND)?)
        })
        .collect::<Result<Vec<_>>>()?;
    godeform_core::io::image::write_rgb_animation(path, &frames, TURNTABLE_DELAY_MS)?;
    Ok(())
}

/// Writes the MCAP recording, logged now (the wall clock): `/target/image` (when
/// given), `/target/calibration` and `/tf`, then `/template`, `/deformed` and
/// `/ground_truth` (when known) point clouds.
pub fn write_mcap(path: &Path, d: &Deformation<'_>) -> Result<()> {
    let mut rec = Recording::create(path)?;
    write_frame(&mut rec, wall_clock_ns(), d)?;
    rec.finish()
}

/// Writes one deformation at time `ns` into an open recording.
pub fn write_frame(rec: &mut Recording, ns: u64, d: &Deformation<'_>) -> Result<()> {
    if let Some(image) = d.image {
        rec.image("/target/image", ns, image)?;
    }
    rec.camera("/target/calibration", ns, d.camera)?;
    let colors = correspondence_colors(d.template)?;
    rec.points("/template", ns, d.template, &colors)?;
    rec.points("/deformed", ns, d.deformed, &colors)?;
    if let Some(truth) = d.truth {
        rec.points("/ground_truth", ns, truth, &vec![TRUTH_COLOR; truth.len()])
            .context("ground truth")?;
    }
    Ok(())
}
