//! Cameras and rendering: [`camera`] (pinhole intrinsics, poses, the template and
//! target view rigs), [`visibility`] (exact ray casts, feature `parry`), and here the CPU
//! renderer: triangle meshes rasterised with a depth buffer into RGB (diffuse
//! shading, per-face colours), depth (camera z, world units, 0 = background) and mask;
//! point clouds splatted as disks into mask and depth. Multi-threaded over bands of
//! rows, each band drawing its primitives in index order, so the result does not
//! depend on the thread count.

pub mod camera;
#[cfg(feature = "parry")]
pub mod visibility;

use glam::{Vec2, Vec3};

use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;
use crate::render::camera::{Camera, Intrinsics, project_camera};

/// A row-major image of `width x height` pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct Image<T> {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Pixels, row by row from the top.
    pub pixels: Vec<T>,
}

impl<T: Clone> Image<T> {
    /// An image filled with `value`.
    pub fn filled(width: u32, height: u32, value: T) -> Image<T> {
        Image {
            width,
            height,
            pixels: vec![value; width as usize * height as usize],
        }
    }

    /// The pixel at column `x`, row `y`.
    pub fn get(&self, x: u32, y: u32) -> &T {
        &self.pixels[y as usize * self.width as usize + x as usize]
    }
}

/// What a mesh render produces.
#[derive(Clone, Debug, PartialEq)]
pub struct Render {
    /// Shaded colour, background where nothing was drawn.
    pub rgb: Image<[u8; 3]>,
    /// Camera-frame z of the nearest surface, 0 where nothing was drawn.
    pub depth: Image<f32>,
    /// Whether a surface covers the pixel.
    pub mask: Image<bool>,
}

/// How faces are coloured.
#[derive(Clone, Copy, Debug)]
pub enum FaceColors<'a> {
    /// One colour for the whole mesh.
    Uniform([u8; 3]),
    /// One colour per face.
    PerFace(&'a [[u8; 3]]),
}

/// Render settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Colour of empty pixels.
    pub background: [u8; 3],
    /// Share of the light that is ambient (the rest comes from the camera, Lambertian,
    /// two-sided so that open parts and inconsistent windings shade alike).
    pub ambient: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            background: [255, 255, 255],
            ambient: 0.35,
        }
    }
}

/// A distinct colour for part `label` (a fixed palette, cycled).
pub fn part_color(label: u32) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 10] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
        [188, 189, 34],
        [23, 190, 207],
    ];
    PALETTE[label as usize % PALETTE.len()]
}

/// Rows per band of the parallel rasteriser.
const BAND_ROWS: u32 = 16;
/// Primitives closer to the camera than this (world units) are not drawn.
const NEAR: f32 = 1e-4;

/// Which primitives (by index) may touch each band of rows, from their vertical extents
/// `(v_min, v_max)` in pixels; in index order within each band.
fn bin(height: u32, extents: impl Iterator<Item = Option<(f32, f32)>>) -> Vec<Vec<u32>> {
    let bands = height.div_ceil(BAND_ROWS) as usize;
    let mut bins = vec![Vec::new(); bands];
    for (i, extent) in extents.enumerate() {
        let Some((lo, hi)) = extent else { continue };
        if hi < 0.0 || lo >= height as f32 {
            continue;
        }
        let first = (lo.max(0.0) as u32 / BAND_ROWS) as usize;
        let last = ((hi.min(height as f32 - 1.0)) as u32 / BAND_ROWS) as usize;
        for b in &mut bins[first..=last.min(bands - 1)] {
            b.push(i as u32);
        }
    }
    bins
}

/// Runs `draw(band, first_row, depth_rows, payload_rows)` for every band in parallel;
/// each band owns its rows of the depth buffer and of one payload buffer.
fn for_each_band<P: Send>(
    k: &Intrinsics,
    depth: &mut [f32],
    payload: &mut [P],
    draw: impl Fn(usize, u32, &mut [f32], &mut [P]) + Sync + Send,
) {
    let stride = (BAND_ROWS * k.width) as usize;
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        depth
            .par_chunks_mut(stride)
            .zip(payload.par_chunks_mut(stride))
            .enumerate()
            .for_each(|(b, (d, p))| draw(b, b as u32 * BAND_ROWS, d, p));
    }
    #[cfg(not(feature = "parallel"))]
    for (b, (d, p)) in depth
        .chunks_mut(stride)
        .zip(payload.chunks_mut(stride))
        .enumerate()
    {
        draw(b, b as u32 * BAND_ROWS, d, p);
    }
}

/// A rasterised mesh: per pixel the nearest face and its depth, and per face its
/// camera-frame geometry; what [`render_mesh`] and the styled renders of
/// [`crate::data::appearance`] shade.
#[derive(Clone, Debug, PartialEq)]
pub struct Raster {
    /// Index of the nearest face, [`Raster::NONE`] where nothing was drawn.
    pub face: Image<u32>,
    /// Camera-frame z of the nearest surface, 0 where nothing was drawn.
    pub depth: Image<f32>,
    /// Per face, its unit normal in the camera frame (winding order; zero for a
    /// degenerate face or one not drawn).
    pub normals: Vec<Vec3>,
    /// Per face, the centroid of its corners in the camera frame (zero when not drawn).
    pub centres: Vec<Vec3>,
}

impl Raster {
    /// The face index of an empty pixel.
    pub const NONE: u32 = u32::MAX;

    /// Whether a surface covers each pixel.
    pub fn mask(&self) -> Image<bool> {
        Image {
            width: self.face.width,
            height: self.face.height,
            pixels: self.face.pixels.iter().map(|&f| f != Self::NONE).collect(),
        }
    }
}

/// Rasterises `mesh` (world coordinates) from `camera` with a depth buffer.
pub fn rasterize_mesh(mesh: &TriMesh, camera: &Camera) -> Result<Raster> {
    mesh.validate()?;
    let k = camera.intrinsics;
    let to_camera = camera.camera_from_world();
    let cam: Vec<Vec3> = mesh
        .positions()
        .iter()
        .map(|&p| to_camera.apply(p))
        .collect();
    // Per face: camera-space corners, or None when a corner is behind the near plane.
    let faces: Vec<Option<[Vec3; 3]>> = mesh
        .faces
        .iter()
        .map(|f| {
            let c = f.map(|i| cam[i as usize]);
            c.iter().all(|p| p.z > NEAR).then_some(c)
        })
        .collect();
    let screen: Vec<Option<[Vec2; 3]>> = faces
        .iter()
        .map(|f| {
            f.and_then(|c| {
                Some([
                    project_camera(&k, c[0])?.pixel,
                    project_camera(&k, c[1])?.pixel,
                    project_camera(&k, c[2])?.pixel,
                ])
            })
        })
        .collect();
    let bins = bin(
        k.height,
        screen.iter().map(|s| {
            s.map(|s| {
                (
                    s[0].y.min(s[1].y).min(s[2].y),
                    s[0].y.max(s[1].y).max(s[2].y),
                )
            })
        }),
    );
    let npix = k.width as usize * k.height as usize;
    let mut depth = vec![f32::INFINITY; npix];
    let mut face_of = vec![Raster::NONE; npix];
    for_each_band(
        &k,
        &mut depth,
        &mut face_of,
        |band, row0, depth, face_of| {
            for &f in &bins[band] {
                let (Some(s), Some(c)) = (screen[f as usize], faces[f as usize]) else {
                    continue;
                };
                rasterize_triangle(&k, row0, depth, s, [c[0].z, c[1].z, c[2].z], |i| {
                    face_of[i] = f
                });
            }
        },
    );
    let (normals, centres) = faces
        .iter()
        .map(|f| match f {
            Some(c) => (
                (c[1] - c[0]).cross(c[2] - c[0]).normalize_or_zero(),
                (c[0] + c[1] + c[2]) / 3.0,
            ),
            None => (Vec3::ZERO, Vec3::ZERO),
        })
        .unzip();
    let (w, h) = (k.width, k.height);
    Ok(Raster {
        face: Image {
            width: w,
            height: h,
            pixels: face_of,
        },
        depth: Image {
            width: w,
            height: h,
            pixels: depth
                .into_iter()
                .map(|d| if d.is_finite() { d } else { 0.0 })
                .collect(),
        },
        normals,
        centres,
    })
}

/// Renders `mesh` (world coordinates) from `camera`: each face in its colour, lit by
/// `options.ambient` plus a two-sided Lambertian light at the camera.
pub fn render_mesh(
    mesh: &TriMesh,
    colors: FaceColors<'_>,
    camera: &Camera,
    options: &RenderOptions,
) -> Result<Render> {
    if let FaceColors::PerFace(c) = colors
        && c.len() != mesh.faces.len()
    {
        return Err(Error::invalid(
            "face colours",
            format!("{} colours for {} faces", c.len(), mesh.faces.len()),
        ));
    }
    let raster = rasterize_mesh(mesh, camera)?;
    let light = |f: u32| {
        let (n, centre) = (raster.normals[f as usize], raster.centres[f as usize]);
        options.ambient + (1.0 - options.ambient) * n.dot(centre.normalize_or_zero()).abs()
    };
    let base = |f: u32| match colors {
        FaceColors::Uniform(c) => c,
        FaceColors::PerFace(c) => c[f as usize],
    };
    let rgb = raster
        .face
        .pixels
        .iter()
        .map(|&f| {
            if f == Raster::NONE {
                options.background
            } else {
                base(f).map(|ch| (f32::from(ch) * light(f)).round().clamp(0.0, 255.0) as u8)
            }
        })
        .collect();
    let mask = raster.mask();
    Ok(Render {
        rgb: Image {
            width: raster.face.width,
            height: raster.face.height,
            pixels: rgb,
        },
        depth: raster.depth,
        mask,
    })
}

/// Draws one triangle into the band starting at `row0` (buffers hold whole rows): for
/// each pixel centre inside it with a nearer perspective-correct depth, stores the depth
/// and calls `hit(pixel index within the band)`.
fn rasterize_triangle(
    k: &Intrinsics,
    row0: u32,
    depth: &mut [f32],
    s: [Vec2; 3],
    z: [f32; 3],
    mut hit: impl FnMut(usize),
) {
    let w = k.width as usize;
    let rows = depth.len() / w;
    let area = (s[1] - s[0]).perp_dot(s[2] - s[0]);
    if area == 0.0 || !area.is_finite() {
        return;
    }
    let (lo, hi) = (s[0].min(s[1]).min(s[2]), s[0].max(s[1]).max(s[2]));
    let x0 = (lo.x - 0.5).ceil().max(0.0) as usize;
    let x1 = ((hi.x - 0.5).floor() as i64).min(w as i64 - 1);
    let y0 = ((lo.y - 0.5).ceil().max(row0 as f32) as usize).max(row0 as usize);
    let y1 = ((hi.y - 0.5).floor() as i64).min(row0 as i64 + rows as i64 - 1);
    if x1 < x0 as i64 || y1 < y0 as i64 {
        return;
    }
    let inv_z = z.map(|z| 1.0 / z);
    for y in y0..=y1 as usize {
        for x in x0..=x1 as usize {
            let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
            let b0 = (s[2] - s[1]).perp_dot(p - s[1]) / area;
            let b1 = (s[0] - s[2]).perp_dot(p - s[2]) / area;
            let b2 = 1.0 - b0 - b1;
            if b0 < 0.0 || b1 < 0.0 || b2 < 0.0 {
                continue;
            }
            let d = 1.0 / (b0 * inv_z[0] + b1 * inv_z[1] + b2 * inv_z[2]);
            let i = (y - row0 as usize) * w + x;
            if d < depth[i] {
                depth[i] = d;
                hit(i);
            }
        }
    }
}

/// Splats `points` (world coordinates) as disks of world radius `radius` facing the
/// camera: returns the mask and the depth of the nearest disk centre per pixel (0 for
/// none). The same splatting serves prediction and ground truth in S-IoU.
pub fn splat_points(
    points: &[Vec3],
    camera: &Camera,
    radius: f32,
) -> Result<(Image<bool>, Image<f32>)> {
    let s = splat(points, camera, radius)?;
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    let depth = s
        .depth
        .into_iter()
        .map(|d| if d.is_finite() { d } else { 0.0 })
        .collect();
    Ok((
        Image {
            width: w,
            height: h,
            pixels: s.covered,
        },
        Image {
            width: w,
            height: h,
            pixels: depth,
        },
    ))
}

/// Splats `points` like [`splat_points`], each pixel taking the colour of its nearest
/// disk (`colors[i]` for point i), `background` elsewhere: a picture of a point cloud.
pub fn splat_colors(
    points: &[Vec3],
    colors: &[[u8; 3]],
    camera: &Camera,
    radius: f32,
    background: [u8; 3],
) -> Result<Image<[u8; 3]>> {
    if colors.len() != points.len() {
        return Err(Error::invalid(
            "point colours",
            format!("{} colours for {} points", colors.len(), points.len()),
        ));
    }
    let s = splat(points, camera, radius)?;
    Ok(Image {
        width: camera.intrinsics.width,
        height: camera.intrinsics.height,
        pixels: s
            .nearest
            .iter()
            .map(|&i| colors.get(i as usize).copied().unwrap_or(background))
            .collect(),
    })
}

/// Per pixel: covered by a disk, depth of the nearest disk centre (infinite for none)
/// and that disk's point index (`u32::MAX` for none).
struct Splats {
    covered: Vec<bool>,
    depth: Vec<f32>,
    nearest: Vec<u32>,
}

fn splat(points: &[Vec3], camera: &Camera, radius: f32) -> Result<Splats> {
    crate::error::check_finite("points", points)?;
    if !(radius > 0.0 && radius.is_finite()) {
        return Err(Error::invalid(
            "radius",
            format!("must be positive, got {radius}"),
        ));
    }
    let k = camera.intrinsics;
    let to_camera = camera.camera_from_world();
    // Per point: pixel centre, pixel radius and depth.
    let disks: Vec<Option<(Vec2, f32, f32)>> = points
        .iter()
        .map(|&p| {
            let c = to_camera.apply(p);
            if c.z <= NEAR {
                return None;
            }
            project_camera(&k, c).map(|pr| (pr.pixel, radius * k.fy / c.z, c.z))
        })
        .collect();
    let bins = bin(
        k.height,
        disks.iter().map(|d| d.map(|(c, r, _)| (c.y - r, c.y + r))),
    );
    let npix = k.width as usize * k.height as usize;
    let mut depth = vec![f32::INFINITY; npix];
    let mut covered = vec![(false, u32::MAX); npix];
    let w = k.width as usize;
    for_each_band(
        &k,
        &mut depth,
        &mut covered,
        |band, row0, depth, covered| {
            let rows = depth.len() / w;
            for &i in &bins[band] {
                let Some((c, r, z)) = disks[i as usize] else {
                    continue;
                };
                let y0 = ((c.y - r - 0.5).ceil().max(row0 as f32)) as usize;
                let y1 = ((c.y + r - 0.5).floor() as i64).min(row0 as i64 + rows as i64 - 1);
                let x0 = (c.x - r - 0.5).ceil().max(0.0) as usize;
                let x1 = ((c.x + r - 0.5).floor() as i64).min(w as i64 - 1);
                for y in y0 as i64..=y1 {
                    for x in x0 as i64..=x1 {
                        let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                        if p.distance_squared(c) <= r * r {
                            let j = (y as usize - row0 as usize) * w + x as usize;
                            if z < depth[j] {
                                depth[j] = z;
                                covered[j] = (true, i);
                            }
                        }
                    }
                }
            }
        },
    );
    let (covered, nearest) = covered.into_iter().unzip();
    Ok(Splats {
        covered,
        depth,
        nearest,
    })
}

/// The world points of a depth image (camera-frame z, 0 where nothing was seen) taken
/// from `camera`, one per covered pixel at the pixel centre, in row-major pixel order:
/// the partial point cloud a depth sensor gives.
pub fn depth_points(depth: &Image<f32>, camera: &Camera) -> Result<Vec<Vec3>> {
    let k = &camera.intrinsics;
    if (depth.width, depth.height) != (k.width, k.height) {
        return Err(Error::invalid(
            "depth image",
            format!(
                "is {}x{} but the camera is {}x{}",
                depth.width, depth.height, k.width, k.height
            ),
        ));
    }
    let mut points = Vec::new();
    for (i, &z) in depth.pixels.iter().enumerate() {
        if !(z.is_finite() && z >= 0.0) {
            return Err(Error::invalid(
                "depth image",
                format!("pixel {i} holds {z}; depths must be finite and >= 0"),
            ));
        }
        if z > 0.0 {
            let (x, y) = (i as u32 % depth.width, i as u32 / depth.width);
            points.push(camera.unproject(Vec2::new(x as f32 + 0.5, y as f32 + 0.5), z));
        }
    }
    Ok(points)
}

/// Silhouette IoU, the paper's S-IoU: `|A and B| / |A or B|` of the masks of `predicted`
/// and `truth` splatted identically (disks of world radius `radius`) from `camera`.
/// 1 when both masks are empty.
pub fn silhouette_iou(
    predicted: &[Vec3],
    truth: &[Vec3],
    camera: &Camera,
    radius: f32,
) -> Result<f64> {
    let (a, _) = splat_points(predicted, camera, radius)?;
    let (b, _) = splat_points(truth, camera, radius)?;
    Ok(mask_iou(&a, &b))
}

/// `|A and B| / |A or B|` of two masks of the same size (1 when both are empty).
pub fn mask_iou(a: &Image<bool>, b: &Image<bool>) -> f64 {
    let (mut both, mut either) = (0usize, 0usize);
    for (&x, &y) in a.pixels.iter().zip(&b.pixels) {
        both += usize::from(x && y);
        either += usize::from(x || y);
    }
    if either == 0 {
        1.0
    } else {
        both as f64 / either as f64
    }
}
