//! How a dataset's renders look (feature `io`): part colours (the original renders),
//! one plain colour, or a random style per shape, so that a network learns shapes
//! rather than the renderer.
//!
//! A random [`Style`] is drawn from a seed: material colours per part, per spatial
//! region or for the whole object; procedural textures (value noise, stripes, wood-like
//! grain) evaluated at the surface's world position; Lambert + Blinn-Phong shading with a
//! random light; a background (white, flat, gradient, noise or clutter); a jittered
//! camera; and image degradations (blur, noise, exposure, JPEG re-encoding). Everything
//! is a pure function of the seed, sequential per image after the (thread-count
//! independent) rasteriser, so a render is the same on any number of threads.

use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;
use crate::render::camera::Camera;
use crate::render::{
    FaceColors, Image, Raster, Render, RenderOptions, part_color, rasterize_mesh, render_mesh,
};
use crate::rng::Rng;

/// The colour of an uncoloured mesh or point cloud: every plain render uses it.
pub const PLAIN_COLOR: [u8; 3] = [180, 180, 180];

/// The look of a dataset's renders.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Appearance {
    /// Each part in a fixed colour for its label ([`part_color`]), light at the camera,
    /// white background: the original renders, byte for byte.
    #[default]
    Parts,
    /// The whole object in [`PLAIN_COLOR`], as an untextured mesh renders.
    Plain,
    /// Target views in a random [`Style`] drawn per shape; template views plain, as
    /// `godeform deform` renders a user's template.
    Random,
}

impl Appearance {
    /// Every appearance, in the order of the `--appearance` help.
    pub const ALL: [Appearance; 3] = [Appearance::Parts, Appearance::Plain, Appearance::Random];

    /// The name used on the command line and in manifests.
    pub fn name(self) -> &'static str {
        match self {
            Appearance::Parts => "parts",
            Appearance::Plain => "plain",
            Appearance::Random => "random",
        }
    }

    /// How template views of a dataset of this appearance are coloured: part colours for
    /// `parts`, plain otherwise.
    pub fn template_views(self) -> Appearance {
        match self {
            Appearance::Parts => Appearance::Parts,
            Appearance::Plain | Appearance::Random => Appearance::Plain,
        }
    }
}

impl std::str::FromStr for Appearance {
    type Err = Error;
    fn from_str(s: &str) -> Result<Appearance> {
        Appearance::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                Error::invalid(
                    "appearance",
                    format!("unknown appearance {s:?} (expected parts, plain or random)"),
                )
            })
    }
}

/// Renders `mesh` with a face-part label per face in a fixed (non-random) appearance:
/// part colours or plain, default light, white background.
pub fn render_fixed(
    mesh: &TriMesh,
    face_parts: &[u32],
    appearance: Appearance,
    camera: &Camera,
) -> Result<Render> {
    match appearance {
        Appearance::Parts => {
            let colors: Vec<[u8; 3]> = face_parts.iter().map(|&p| part_color(p)).collect();
            render_mesh(
                mesh,
                FaceColors::PerFace(&colors),
                camera,
                &RenderOptions::default(),
            )
        }
        Appearance::Plain => render_mesh(
            mesh,
            FaceColors::Uniform(PLAIN_COLOR),
            camera,
            &RenderOptions::default(),
        ),
        Appearance::Random => Err(Error::invalid(
            "appearance",
            "a random appearance needs a drawn style (appearance::Style)",
        )),
    }
}

/// Realistic material colours (sRGB): woods, metals, plastics, fabrics, paints.
const MATERIALS: [[u8; 3]; 16] = [
    [196, 154, 108], // light wood
    [120, 78, 45],   // dark wood
    [165, 165, 170], // aluminium
    [80, 82, 88],    // dark metal
    [32, 32, 34],    // black plastic
    [236, 234, 228], // white plastic
    [178, 40, 36],   // red paint
    [42, 72, 158],   // blue paint
    [62, 120, 66],   // green paint
    [222, 182, 52],  // yellow paint
    [204, 188, 160], // beige fabric
    [118, 72, 48],   // brown leather
    [226, 120, 40],  // orange plastic
    [40, 128, 132],  // teal
    [150, 120, 170], // lilac
    [104, 110, 96],  // olive grey
];

/// A procedural texture on a part, evaluated at world positions (canonical units).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Texture {
    /// The albedo alone.
    None,
    /// Smooth value noise mixing the albedo with `other` (`frequency` cells per unit).
    Noise {
        frequency: f32,
        other: Vec3,
        seed: u64,
    },
    /// Bands across `direction`, `frequency` per unit, alternating with `other`.
    Stripes {
        direction: Vec3,
        frequency: f32,
        other: Vec3,
    },
    /// Wood-like rings around `axis` (through the origin), perturbed by noise.
    Grain {
        axis: Vec3,
        frequency: f32,
        other: Vec3,
        seed: u64,
    },
}

/// How colours are laid on the object.
#[derive(Clone, Debug, PartialEq)]
enum Coloring {
    /// One material for every part.
    Single(Material),
    /// A material per part label (drawn independently of the part's role).
    PerPart(Vec<Material>),
    /// Two materials either side of a plane through the origin, whatever the parts.
    Split {
        normal: Vec3,
        offset: f32,
        sides: [Material; 2],
    },
}

/// A colour (linear 0..1 sRGB values) and a texture.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Material {
    albedo: Vec3,
    texture: Texture,
}

/// The light of a styled render, in the camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Light {
    /// Unit direction towards the light.
    direction: Vec3,
    /// Colour times intensity of the direct light.
    color: Vec3,
    /// Colour times intensity of the ambient light.
    ambient: Vec3,
    /// Weight of the Blinn-Phong highlight.
    specular: f32,
    /// Blinn-Phong exponent.
    shininess: f32,
}

/// The background behind the object.
#[derive(Clone, Debug, PartialEq)]
enum Background {
    White,
    Flat(Vec3),
    Gradient {
        from: Vec3,
        to: Vec3,
        direction: Vec2,
    },
    Noise {
        base: Vec3,
        other: Vec3,
        frequency: f32,
        seed: u64,
    },
    /// Random rectangles and disks over a gradient: a stand-in for a cluttered scene.
    Clutter {
        seed: u64,
    },
}

/// Image degradations, applied in this order after compositing.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Degradation {
    /// Gaussian blur sigma, pixels (0: none).
    blur: f32,
    /// Exposure gain and gamma.
    gain: f32,
    gamma: f32,
    /// Gaussian noise sigma, grey levels (0: none).
    noise: f32,
    /// JPEG re-encoding quality (0: none).
    jpeg_quality: u8,
    /// Seed of the noise.
    seed: u64,
}

/// The camera jitter of a styled target view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraJitter {
    /// Scale of the focal length (above 1: a narrower field of view).
    pub focal: f32,
    /// Scale of the distance to the object centre.
    pub distance: f32,
    /// Shift of the principal point, as a share of the image width and height.
    pub shift: Vec2,
}

impl CameraJitter {
    /// `camera` moved along its view axis and with its intrinsics changed; the object at
    /// the origin stays in view.
    pub fn apply(&self, camera: &Camera) -> Camera {
        let mut out = *camera;
        let eye = camera.world_from_camera.apply(Vec3::ZERO);
        let moved = eye * self.distance;
        out.world_from_camera.translation = moved;
        let k = &mut out.intrinsics;
        k.fx *= self.focal;
        k.fy *= self.focal;
        k.cx += self.shift.x * k.width as f32;
        k.cy += self.shift.y * k.height as f32;
        out
    }
}

/// A random look of one shape's target view.
#[derive(Clone, Debug, PartialEq)]
pub struct Style {
    coloring: Coloring,
    light: Light,
    background: Background,
    degradation: Degradation,
    /// The camera jitter of the view.
    pub camera: CameraJitter,
}

fn uniform(rng: &mut Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.next_f64() as f32
}

fn chance(rng: &mut Rng, p: f64) -> bool {
    rng.next_f64() < p
}

fn unit_vector(rng: &mut Rng) -> Vec3 {
    loop {
        let v = Vec3::new(
            uniform(rng, -1.0, 1.0),
            uniform(rng, -1.0, 1.0),
            uniform(rng, -1.0, 1.0),
        );
        let l = v.length();
        if l > 0.1 && l <= 1.0 {
            return v / l;
        }
    }
}

fn srgb(c: [u8; 3]) -> Vec3 {
    Vec3::new(f32::from(c[0]), f32::from(c[1]), f32::from(c[2])) / 255.0
}

/// A colour: a jittered material colour, or (a quarter of the time) any colour.
fn random_color(rng: &mut Rng) -> Vec3 {
    if chance(rng, 0.25) {
        return Vec3::new(
            rng.next_f64() as f32,
            rng.next_f64() as f32,
            rng.next_f64() as f32,
        );
    }
    let base = srgb(MATERIALS[rng.below(MATERIALS.len() as u64) as usize]);
    let brightness = uniform(rng, 0.8, 1.2);
    let tint = Vec3::new(
        uniform(rng, 0.92, 1.08),
        uniform(rng, 0.92, 1.08),
        uniform(rng, 0.92, 1.08),
    );
    (base * brightness * tint).clamp(Vec3::ZERO, Vec3::ONE)
}

fn random_material(rng: &mut Rng) -> Material {
    let albedo = random_color(rng);
    let other = if chance(rng, 0.5) {
        albedo * uniform(rng, 0.45, 0.8)
    } else {
        random_color(rng)
    };
    let texture = match rng.below(10) {
        0..=5 => Texture::None,
        6 => Texture::Noise {
            frequency: uniform(rng, 3.0, 20.0),
            other,
            seed: rng.next_u64(),
        },
        7 | 8 => Texture::Stripes {
            direction: unit_vector(rng),
            frequency: uniform(rng, 4.0, 25.0),
            other,
        },
        _ => Texture::Grain {
            axis: unit_vector(rng),
            frequency: uniform(rng, 15.0, 45.0),
            other: albedo * uniform(rng, 0.55, 0.8),
            seed: rng.next_u64(),
        },
    };
    Material { albedo, texture }
}

impl Style {
    /// Draws a style for a shape whose face labels are below `parts`.
    pub fn draw(rng: &mut Rng, parts: usize) -> Style {
        let coloring = match rng.below(10) {
            0..=3 => Coloring::Single(random_material(rng)),
            4..=7 => Coloring::PerPart((0..parts.max(1)).map(|_| random_material(rng)).collect()),
            _ => Coloring::Split {
                normal: unit_vector(rng),
                offset: uniform(rng, -0.15, 0.15),
                sides: [random_material(rng), random_material(rng)],
            },
        };
        let light_tint = Vec3::new(
            uniform(rng, 0.85, 1.0),
            uniform(rng, 0.85, 1.0),
            uniform(rng, 0.85, 1.0),
        );
        let intensity = uniform(rng, 0.6, 1.15);
        let ambient = uniform(rng, 0.12, 0.5);
        let light = Light {
            // Towards the camera side (camera frame: the camera looks along +z).
            direction: Vec3::new(uniform(rng, -1.2, 1.2), uniform(rng, -1.2, 0.8), -1.0)
                .normalize(),
            color: light_tint * intensity,
            ambient: light_tint * ambient,
            specular: if chance(rng, 0.6) {
                uniform(rng, 0.05, 0.5)
            } else {
                0.0
            },
            shininess: uniform(rng, 8.0, 64.0),
        };
        let background = match rng.below(20) {
            0..=5 => Background::White,
            6..=9 => Background::Flat(random_color(rng)),
            10..=12 => {
                let a = uniform(rng, 0.0, std::f32::consts::TAU);
                Background::Gradient {
                    from: random_color(rng),
                    to: random_color(rng),
                    direction: Vec2::new(a.cos(), a.sin()),
                }
            }
            13..=15 => Background::Noise {
                base: random_color(rng),
                other: random_color(rng),
                frequency: uniform(rng, 2.0, 12.0),
                seed: rng.next_u64(),
            },
            _ => Background::Clutter {
                seed: rng.next_u64(),
            },
        };
        let degradation = Degradation {
            blur: if chance(rng, 0.35) {
                uniform(rng, 0.3, 1.2)
            } else {
                0.0
            },
            gain: if chance(rng, 0.5) {
                uniform(rng, 0.7, 1.3)
            } else {
                1.0
            },
            gamma: if chance(rng, 0.5) {
                uniform(rng, 0.8, 1.25)
            } else {
                1.0
            },
            noise: if chance(rng, 0.5) {
                uniform(rng, 1.0, 8.0)
            } else {
                0.0
            },
            jpeg_quality: if chance(rng, 0.4) {
                rng.below(56) as u8 + 40
            } else {
                0
            },
            seed: rng.next_u64(),
        };
        let camera = CameraJitter {
            focal: uniform(rng, 0.85, 1.2),
            distance: uniform(rng, 0.95, 1.25),
            shift: Vec2::new(uniform(rng, -0.06, 0.06), uniform(rng, -0.06, 0.06)),
        };
        Style {
            coloring,
            light,
            background,
            degradation,
            camera,
        }
    }

    /// Renders `mesh` (face part labels `face_parts`) from `camera` in this style. The
    /// camera is used as given: apply [`Style::camera`] first to jitter it. Depth and
    /// mask are the object's, whatever the background.
    pub fn render(&self, mesh: &TriMesh, face_parts: &[u32], camera: &Camera) -> Result<Render> {
        if face_parts.len() != mesh.faces.len() {
            return Err(Error::invalid(
                "face parts",
                format!("{} labels for {} faces", face_parts.len(), mesh.faces.len()),
            ));
        }
        let raster = rasterize_mesh(mesh, camera)?;
        let (w, h) = (raster.face.width, raster.face.height);
        let mut rgb: Vec<Vec3> = Vec::with_capacity(raster.face.pixels.len());
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                let f = raster.face.pixels[i];
                let c = if f == Raster::NONE {
                    self.background.at(x, y, w, h)
                } else {
                    self.shade(&raster, f, face_parts[f as usize], camera, x, y)
                };
                rgb.push(c);
            }
        }
        let rgb = self.degradation.apply(rgb, w, h)?;
        let mask = raster.mask();
        Ok(Render {
            rgb,
            depth: raster.depth,
            mask,
        })
    }

    fn material(&self, part: u32, world: Vec3) -> &Material {
        match &self.coloring {
            Coloring::Single(m) => m,
            Coloring::PerPart(m) => &m[part as usize % m.len()],
            Coloring::Split {
                normal,
                offset,
                sides,
            } => &sides[usize::from(world.dot(*normal) > *offset)],
        }
    }

    /// The colour (0..1) of face `f` at pixel (x, y).
    fn shade(&self, raster: &Raster, f: u32, part: u32, camera: &Camera, x: u32, y: u32) -> Vec3 {
        let depth = raster.depth.pixels[(y * raster.depth.width + x) as usize];
        let pixel = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
        let world = camera.unproject(pixel, depth);
        let m = self.material(part, world);
        let albedo = m.texture.albedo(m.albedo, world);
        let k = &camera.intrinsics;
        let to_eye = -Vec3::new((pixel.x - k.cx) / k.fx, (pixel.y - k.cy) / k.fy, 1.0).normalize();
        let mut n = raster.normals[f as usize];
        if n.dot(to_eye) < 0.0 {
            n = -n;
        }
        let l = &self.light;
        let diffuse = n.dot(l.direction).max(0.0);
        let half = (l.direction + to_eye).normalize_or_zero();
        let highlight = l.specular * n.dot(half).max(0.0).powf(l.shininess);
        albedo * (l.ambient + l.color * diffuse) + l.color * highlight
    }
}

impl Texture {
    /// The colour at `p` of a surface of colour `albedo`.
    fn albedo(&self, albedo: Vec3, p: Vec3) -> Vec3 {
        match *self {
            Texture::None => albedo,
            Texture::Noise {
                frequency,
                other,
                seed,
            } => albedo.lerp(other, value_noise(seed, p * frequency)),
            Texture::Stripes {
                direction,
                frequency,
                other,
            } => {
                let t = (p.dot(direction) * frequency).fract().abs();
                if t < 0.5 { albedo } else { other }
            }
            Texture::Grain {
                axis,
                frequency,
                other,
                seed,
            } => {
                let radial = (p - axis * p.dot(axis)).length();
                let wobble = 0.6 * value_noise(seed, p * 4.0);
                let ring = 0.5
                    + 0.5 * ((radial + 0.05 * wobble) * frequency * std::f32::consts::TAU).sin();
                albedo.lerp(other, ring * ring)
            }
        }
    }
}

impl Background {
    /// The colour (0..1) of background pixel (x, y) of a `w x h` image.
    fn at(&self, x: u32, y: u32, w: u32, h: u32) -> Vec3 {
        let uv = Vec2::new((x as f32 + 0.5) / w as f32, (y as f32 + 0.5) / h as f32);
        match self {
            Background::White => Vec3::ONE,
            Background::Flat(c) => *c,
            Background::Gradient {
                from,
                to,
                direction,
            } => {
                let t = ((uv - Vec2::splat(0.5)).dot(*direction) + 0.5).clamp(0.0, 1.0);
                from.lerp(*to, t)
            }
            Background::Noise {
                base,
                other,
                frequency,
                seed,
            } => base.lerp(*other, value_noise(*seed, (uv * *frequency).extend(0.0))),
            Background::Clutter { seed } => clutter(*seed, uv),
        }
    }
}

/// A cluttered scene at `uv` (0..1): a gradient with 12 rectangles and disks of random
/// colours drawn over it, later ones on top.
fn clutter(seed: u64, uv: Vec2) -> Vec3 {
    let mut rng = Rng::new(seed);
    let base = random_color(&mut rng);
    let mut c = base.lerp(random_color(&mut rng), uv.y);
    for _ in 0..12 {
        let centre = Vec2::new(rng.next_f64() as f32, rng.next_f64() as f32);
        let size = Vec2::new(uniform(&mut rng, 0.05, 0.35), uniform(&mut rng, 0.05, 0.35));
        let color = random_color(&mut rng);
        let disk = chance(&mut rng, 0.4);
        let d = (uv - centre) / size;
        let inside = if disk {
            d.length_squared() <= 1.0
        } else {
            d.x.abs() <= 1.0 && d.y.abs() <= 1.0
        };
        if inside {
            c = color;
        }
    }
    c
}

/// Smooth 3D value noise in [0, 1]: random values at integer lattice points (from
/// `seed`), interpolated with smoothstep weights.
pub fn value_noise(seed: u64, p: Vec3) -> f32 {
    let cell = p.floor();
    let t = p - cell;
    let s = t * t * (Vec3::splat(3.0) - 2.0 * t);
    let corner = |dx: i64, dy: i64, dz: i64| {
        let (x, y, z) = (cell.x as i64 + dx, cell.y as i64 + dy, cell.z as i64 + dz);
        let mut h = seed ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        h ^= (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        h ^= (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
        h ^= h >> 33;
        h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
        h ^= h >> 33;
        (h >> 40) as f32 / (1u64 << 24) as f32
    };
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let x00 = lerp(corner(0, 0, 0), corner(1, 0, 0), s.x);
    let x10 = lerp(corner(0, 1, 0), corner(1, 1, 0), s.x);
    let x01 = lerp(corner(0, 0, 1), corner(1, 0, 1), s.x);
    let x11 = lerp(corner(0, 1, 1), corner(1, 1, 1), s.x);
    lerp(lerp(x00, x10, s.y), lerp(x01, x11, s.y), s.z)
}

impl Degradation {
    /// Blur, exposure, noise and JPEG re-encoding of a composited image (0..1 values).
    fn apply(&self, mut rgb: Vec<Vec3>, w: u32, h: u32) -> Result<Image<[u8; 3]>> {
        if self.blur > 0.0 {
            rgb = gaussian_blur(&rgb, w as usize, h as usize, self.blur);
        }
        let mut rng = Rng::new(self.seed);
        let pixels = rgb
            .iter()
            .map(|c| {
                let exposed = (*c * self.gain)
                    .clamp(Vec3::ZERO, Vec3::ONE)
                    .powf(self.gamma)
                    * 255.0;
                let noisy = if self.noise > 0.0 {
                    exposed
                        + Vec3::splat(self.noise)
                            * Vec3::new(
                                rng.normal() as f32,
                                rng.normal() as f32,
                                rng.normal() as f32,
                            )
                } else {
                    exposed
                };
                noisy.to_array().map(|v| v.round().clamp(0.0, 255.0) as u8)
            })
            .collect();
        let image = Image {
            width: w,
            height: h,
            pixels,
        };
        if self.jpeg_quality == 0 {
            return Ok(image);
        }
        jpeg_round_trip(&image, self.jpeg_quality)
    }
}

/// A separable Gaussian blur of `sigma` pixels (radius 3 sigma, edges clamped).
fn gaussian_blur(rgb: &[Vec3], w: usize, h: usize, sigma: f32) -> Vec<Vec3> {
    let r = (3.0 * sigma).ceil() as i64;
    let weights: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f32 = weights.iter().sum();
    let pass = |src: &[Vec3], horizontal: bool| -> Vec<Vec3> {
        let mut out = vec![Vec3::ZERO; src.len()];
        for y in 0..h {
            for x in 0..w {
                let mut acc = Vec3::ZERO;
                for (j, wt) in weights.iter().enumerate() {
                    let d = j as i64 - r;
                    let (sx, sy) = if horizontal {
                        ((x as i64 + d).clamp(0, w as i64 - 1) as usize, y)
                    } else {
                        (x, (y as i64 + d).clamp(0, h as i64 - 1) as usize)
                    };
                    acc += src[sy * w + sx] * *wt;
                }
                out[y * w + x] = acc / total;
            }
        }
        out
    };
    pass(&pass(rgb, true), false)
}

/// `image` encoded as a JPEG of `quality` (1..100, 4:2:0 chroma) and decoded again.
pub fn jpeg_round_trip(image: &Image<[u8; 3]>, quality: u8) -> Result<Image<[u8; 3]>> {
    let (w, h) = (image.width, image.height);
    if w > u32::from(u16::MAX) || h > u32::from(u16::MAX) {
        return Err(Error::invalid(
            "JPEG re-encoding",
            format!("{w}x{h} is too large"),
        ));
    }
    let bytes: Vec<u8> = image.pixels.iter().flatten().copied().collect();
    let mut out = Vec::new();
    let mut encoder = jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100));
    encoder.set_sampling_factor(jpeg_encoder::SamplingFactor::R_4_2_0);
    encoder
        .encode(&bytes, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| Error::format("JPEG", e.to_string()))?;
    crate::io::image::decode_rgb(&out)
}
