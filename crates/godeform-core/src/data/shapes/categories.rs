//! The generators, one per category, each with several structural variants.

use glam::{Mat3, Vec3};

use super::Shape;
use super::primitives::{ShapeBuilder, arc};
use crate::error::{Error, Result};
use crate::rng::Rng;

/// The paper's categories, seven seen in training and four unseen, then eight more
/// (ShapeNet categories) that a dataset adds to the seen ones on request
/// ([`Category::extra`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Category {
    /// Seen.
    Chair,
    /// Seen.
    Table,
    /// Seen.
    Airplane,
    /// Seen.
    Car,
    /// Seen.
    Cabinet,
    /// Seen.
    Bowl,
    /// Seen.
    Bottle,
    /// Unseen.
    Mug,
    /// Unseen.
    Teapot,
    /// Unseen.
    LotionPump,
    /// Unseen.
    Camera,
    /// Seen, extra.
    Lamp,
    /// Seen, extra.
    Display,
    /// Seen, extra.
    Loudspeaker,
    /// Seen, extra.
    Watercraft,
    /// Seen, extra.
    Bench,
    /// Seen, extra.
    Rifle,
    /// Seen, extra.
    Telephone,
    /// Seen, extra.
    Faucet,
}

impl Category {
    /// Every category: the paper's seen, its unseen, then the extra ones.
    pub const ALL: [Category; 19] = [
        Category::Chair,
        Category::Table,
        Category::Airplane,
        Category::Car,
        Category::Cabinet,
        Category::Bowl,
        Category::Bottle,
        Category::Mug,
        Category::Teapot,
        Category::LotionPump,
        Category::Camera,
        Category::Lamp,
        Category::Display,
        Category::Loudspeaker,
        Category::Watercraft,
        Category::Bench,
        Category::Rifle,
        Category::Telephone,
        Category::Faucet,
    ];

    /// The paper's eleven categories, seen then unseen, without the extra ones.
    pub fn paper() -> impl Iterator<Item = Category> {
        Category::ALL.into_iter().filter(|c| !c.extra())
    }

    /// The extra seen categories, in [`Category::ALL`] order.
    pub fn extras() -> impl Iterator<Item = Category> {
        Category::ALL.into_iter().filter(|c| c.extra())
    }

    /// The name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Category::Chair => "chair",
            Category::Table => "table",
            Category::Airplane => "airplane",
            Category::Car => "car",
            Category::Cabinet => "cabinet",
            Category::Bowl => "bowl",
            Category::Bottle => "bottle",
            Category::Mug => "mug",
            Category::Teapot => "teapot",
            Category::LotionPump => "lotion_pump",
            Category::Camera => "camera",
            Category::Lamp => "lamp",
            Category::Display => "display",
            Category::Loudspeaker => "loudspeaker",
            Category::Watercraft => "watercraft",
            Category::Bench => "bench",
            Category::Rifle => "rifle",
            Category::Telephone => "telephone",
            Category::Faucet => "faucet",
        }
    }

    /// Whether the category is among those the model is trained on.
    pub fn seen(self) -> bool {
        !matches!(
            self,
            Category::Mug | Category::Teapot | Category::LotionPump | Category::Camera
        )
    }

    /// Whether the category is one of the extra seen ones, beyond the paper's split, that
    /// a dataset holds only when asked (`DatasetConfig::extra_categories`).
    pub fn extra(self) -> bool {
        // They are declared last, from the lamp on.
        self >= Category::Lamp
    }

    /// The structural variants the generator chooses from.
    pub fn variants(self) -> &'static [&'static str] {
        match self {
            Category::Chair => &["four_legged", "sofa", "swivel", "stool_with_back"],
            Category::Table => &["rectangular", "round_pedestal", "two_tier"],
            Category::Airplane => &["airliner", "delta_jet", "propeller"],
            Category::Car => &["sedan", "suv", "pickup", "sports"],
            Category::Cabinet => &["drawers", "two_door", "open_shelves"],
            Category::Bowl => &["deep", "shallow_dish", "footed"],
            Category::Bottle => &["wine", "water", "jug"],
            Category::Mug => &["straight", "tapered", "wide_cup"],
            Category::Teapot => &["round", "tall", "squat"],
            Category::LotionPump => &["round", "tall_slim", "squat"],
            Category::Camera => &["dslr", "compact", "instant"],
            Category::Lamp => &["desk", "floor", "table"],
            Category::Display => &["monitor", "tv", "all_in_one"],
            Category::Loudspeaker => &["bookshelf", "tower", "cylinder"],
            Category::Watercraft => &["sailboat", "motorboat", "canoe"],
            Category::Bench => &["park", "backless", "storage"],
            Category::Rifle => &["bolt_action", "assault", "shotgun"],
            Category::Telephone => &["desk", "mobile", "flip"],
            Category::Faucet => &["single_lever", "gooseneck", "two_handle"],
        }
    }
}

impl std::str::FromStr for Category {
    type Err = Error;

    fn from_str(s: &str) -> Result<Category> {
        Category::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| {
                Error::invalid(
                    "category",
                    format!(
                        "unknown category {s:?} (expected one of {})",
                        Category::ALL.map(|c| c.name()).join(", ")
                    ),
                )
            })
    }
}

/// By name, as in manifests.
#[cfg(feature = "io")]
impl serde::Serialize for Category {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

#[cfg(feature = "io")]
impl<'de> serde::Deserialize<'de> for Category {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Category, D::Error> {
        let name = String::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

/// Uniform in `[lo, hi)`.
fn u(rng: &mut Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.next_f64() as f32
}

const SEG: usize = 24;

/// The generator's random stream for a shape, after its first draw: the variant.
fn start(category: Category, seed: u64) -> (Rng, &'static str) {
    let mut rng = Rng::new(seed ^ (category as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let variants = category.variants();
    let variant = variants[rng.below(variants.len() as u64) as usize];
    (rng, variant)
}

/// The structural variant [`generate`] builds for this category and seed, without
/// building it.
pub fn variant(category: Category, seed: u64) -> &'static str {
    start(category, seed).1
}

/// Generates one shape of `category`; the result depends only on the category and seed.
pub fn generate(category: Category, seed: u64) -> Result<Shape> {
    let (mut rng, variant) = start(category, seed);
    let mut b = ShapeBuilder::new();
    match category {
        Category::Chair => chair(&mut b, &mut rng, variant),
        Category::Table => table(&mut b, &mut rng, variant),
        Category::Airplane => airplane(&mut b, &mut rng, variant),
        Category::Car => car(&mut b, &mut rng, variant),
        Category::Cabinet => cabinet(&mut b, &mut rng, variant),
        Category::Bowl => bowl(&mut b, &mut rng, variant),
        Category::Bottle => bottle(&mut b, &mut rng, variant),
        Category::Mug => mug(&mut b, &mut rng, variant),
        Category::Teapot => teapot(&mut b, &mut rng, variant),
        Category::LotionPump => lotion_pump(&mut b, &mut rng, variant),
        Category::Camera => camera(&mut b, &mut rng, variant),
        Category::Lamp => lamp(&mut b, &mut rng, variant),
        Category::Display => display(&mut b, &mut rng, variant),
        Category::Loudspeaker => loudspeaker(&mut b, &mut rng, variant),
        Category::Watercraft => watercraft(&mut b, &mut rng, variant),
        Category::Bench => bench(&mut b, &mut rng, variant),
        Category::Rifle => rifle(&mut b, &mut rng, variant),
        Category::Telephone => telephone(&mut b, &mut rng, variant),
        Category::Faucet => faucet(&mut b, &mut rng, variant),
    }
    let (mut mesh, face_parts, parts) = b.finish();
    crate::geometry::frame::normalize(&mut mesh.vertices.positions)?;
    Ok(Shape {
        category,
        variant,
        mesh,
        face_parts,
        parts,
    })
}

fn chair(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    let (w, d) = (u(rng, 0.4, 0.6), u(rng, 0.4, 0.6));
    let seat_h = u(rng, 0.4, 0.5);
    let t = u(rng, 0.04, 0.08);
    let back_h = u(rng, 0.35, 0.6);
    match variant {
        "sofa" => {
            let w = w * u(rng, 2.5, 3.5);
            let (seat_h, t) = (seat_h * 0.8, t * 3.0);
            b.cuboid(
                "seat",
                Vec3::new(0.0, seat_h - t / 2.0, 0.0),
                Vec3::new(w, t, d * 1.4),
            );
            b.cuboid(
                "back",
                Vec3::new(0.0, seat_h + back_h * 0.4, -d * 0.6),
                Vec3::new(w, back_h * 1.2, t),
            );
            let arm_h = u(rng, 0.15, 0.3);
            for s in [-1.0, 1.0] {
                b.cuboid(
                    "arm",
                    Vec3::new(s * (w / 2.0 + t / 2.0), seat_h + arm_h / 2.0 - t, 0.0),
                    Vec3::new(t, arm_h + t, d * 1.4),
                );
            }
            b.corner_legs(w / 2.0 - 0.05, d * 0.7 - 0.05, seat_h - t, 0.06);
        }
        "swivel" => {
            b.cuboid("seat", Vec3::new(0.0, seat_h, 0.0), Vec3::new(w, t, d));
            b.cuboid(
                "back",
                Vec3::new(0.0, seat_h + back_h / 2.0 + 0.05, -d / 2.0),
                Vec3::new(w * 0.9, back_h, t),
            );
            b.cylinder(
                "column",
                Vec3::new(0.0, 0.08, 0.0),
                0.03,
                0.03,
                seat_h - 0.08,
                SEG,
            );
            let spokes = 5;
            let reach = u(rng, 0.25, 0.35);
            for i in 0..spokes {
                let a = std::f32::consts::TAU * i as f32 / spokes as f32;
                let tip = Vec3::new(reach * a.cos(), 0.05, reach * a.sin());
                b.rod("base", Vec3::new(0.0, 0.08, 0.0), tip, 0.02, 10);
                b.ellipsoid("wheel", tip - Vec3::Y * 0.025, Vec3::splat(0.03), 6, 10);
            }
        }
        "stool_with_back" => {
            let r = w * 0.5;
            b.cylinder("seat", Vec3::new(0.0, seat_h, 0.0), r, r, t, SEG);
            let legs = 3 + rng.below(2) as usize;
            for i in 0..legs {
                let a = std::f32::consts::TAU * i as f32 / legs as f32;
                let foot = Vec3::new(r * 1.1 * a.cos(), 0.0, r * 1.1 * a.sin());
                b.rod(
                    "leg",
                    foot,
                    Vec3::new(r * 0.7 * a.cos(), seat_h, r * 0.7 * a.sin()),
                    0.02,
                    10,
                );
            }
            b.rod(
                "back",
                Vec3::new(0.0, seat_h, -r * 0.8),
                Vec3::new(0.0, seat_h + back_h * 0.6, -r * 0.9),
                0.02,
                10,
            );
            b.cuboid(
                "back",
                Vec3::new(0.0, seat_h + back_h * 0.7, -r * 0.9),
                Vec3::new(w * 0.7, back_h * 0.3, t * 0.6),
            );
        }
        _ => {
            b.cuboid("seat", Vec3::new(0.0, seat_h, 0.0), Vec3::new(w, t, d));
            let leg = u(rng, 0.03, 0.06);
            b.corner_legs(w / 2.0 - leg, d / 2.0 - leg, seat_h, leg);
            let slats = rng.below(3);
            if slats == 0 {
                b.cuboid(
                    "back",
                    Vec3::new(0.0, seat_h + back_h / 2.0, -d / 2.0 + t / 2.0),
                    Vec3::new(w, back_h, t),
                );
            } else {
                for s in [-1.0, 1.0] {
                    b.cuboid(
                        "back",
                        Vec3::new(
                            s * (w / 2.0 - leg),
                            seat_h + back_h / 2.0,
                            -d / 2.0 + leg / 2.0,
                        ),
                        Vec3::new(leg, back_h, leg),
                    );
                }
                for i in 0..=slats {
                    let y = seat_h + back_h * (0.45 + 0.5 * i as f32 / slats as f32);
                    b.cuboid(
                        "back",
                        Vec3::new(0.0, y, -d / 2.0 + leg / 2.0),
                        Vec3::new(w, back_h * 0.12, leg * 0.8),
                    );
                }
            }
        }
    }
}

fn table(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    let h = u(rng, 0.6, 0.8);
    let t = u(rng, 0.03, 0.07);
    match variant {
        "round_pedestal" => {
            let r = u(rng, 0.35, 0.6);
            b.cylinder("top", Vec3::new(0.0, h - t, 0.0), r, r, t, 40);
            b.cylinder(
                "pedestal",
                Vec3::new(0.0, 0.05, 0.0),
                u(rng, 0.03, 0.07),
                u(rng, 0.03, 0.06),
                h - t - 0.05,
                SEG,
            );
            let foot = r * u(rng, 0.4, 0.7);
            b.cylinder("base", Vec3::ZERO, foot, foot * 0.8, 0.05, 32);
        }
        "two_tier" => {
            let (w, d) = (u(rng, 0.8, 1.6), u(rng, 0.5, 0.9));
            b.cuboid("top", Vec3::new(0.0, h - t / 2.0, 0.0), Vec3::new(w, t, d));
            b.cuboid(
                "shelf",
                Vec3::new(0.0, h * u(rng, 0.2, 0.4), 0.0),
                Vec3::new(w * 0.92, t * 0.8, d * 0.92),
            );
            let leg = u(rng, 0.04, 0.07);
            b.corner_legs(w / 2.0 - leg, d / 2.0 - leg, h - t, leg);
        }
        _ => {
            let (w, d) = (u(rng, 0.8, 2.0), u(rng, 0.5, 1.0));
            b.cuboid("top", Vec3::new(0.0, h - t / 2.0, 0.0), Vec3::new(w, t, d));
            let leg = u(rng, 0.04, 0.09);
            let inset = u(rng, 0.0, 0.1);
            b.corner_legs(w / 2.0 - leg - inset, d / 2.0 - leg - inset, h - t, leg);
            if rng.below(2) == 0 {
                b.cuboid(
                    "apron",
                    Vec3::new(0.0, h - t - 0.04, 0.0),
                    Vec3::new(w - 2.0 * inset - leg, 0.08, d - 2.0 * inset - leg),
                );
            }
        }
    }
}

fn airplane(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    // Nose towards +z, wings along x.
    let len = u(rng, 2.0, 3.0);
    let r = len * u(rng, 0.04, 0.07);
    let fuselage: Vec<(f32, f32)> = (0..=12)
        .map(|i| {
            let t = i as f32 / 12.0;
            let taper = if t < 0.15 {
                (t / 0.15).sqrt()
            } else if t > 0.75 {
                1.0 - 0.7 * ((t - 0.75) / 0.25)
            } else {
                1.0
            };
            (r * taper.max(0.05), len * t)
        })
        .collect();
    // The lathe runs along y; turn it to lie along z.
    let mut body = ShapeBuilder::new();
    body.lathe("fuselage", Vec3::ZERO, &fuselage, SEG);
    let (mesh, _, _) = body.finish();
    let turn = Mat3::from_rotation_x(std::f32::consts::FRAC_PI_2);
    let v: Vec<Vec3> = mesh
        .positions()
        .iter()
        .map(|&p| turn * (p - Vec3::Y * len / 2.0))
        .collect();
    b.add("fuselage", &v, &mesh.faces);
    let span = len
        * match variant {
            "delta_jet" => u(rng, 0.5, 0.7),
            "propeller" => u(rng, 0.9, 1.2),
            _ => u(rng, 0.8, 1.1),
        };
    let chord = len
        * if variant == "delta_jet" {
            u(rng, 0.35, 0.5)
        } else {
            u(rng, 0.1, 0.16)
        };
    let sweep = match variant {
        "airliner" => u(rng, 0.3, 0.5),
        "delta_jet" => 0.9,
        _ => 0.0,
    };
    for s in [-1.0f32, 1.0] {
        let ang = s * sweep.atan();
        let wing_c = Vec3::new(s * span / 4.0, 0.0, -span / 4.0 * sweep);
        b.oriented_box(
            "wing",
            wing_c,
            Vec3::new(span / 2.0, r * 0.25, chord),
            Mat3::from_rotation_y(ang),
        );
        b.oriented_box(
            "stabilizer",
            Vec3::new(s * span * 0.12, r * 0.3, -len * 0.45),
            Vec3::new(span * 0.22, r * 0.15, chord * 0.5),
            Mat3::IDENTITY,
        );
    }
    b.oriented_box(
        "fin",
        Vec3::new(0.0, r * 1.5, -len * 0.42),
        Vec3::new(r * 0.15, r * 2.5, chord * 0.7),
        Mat3::IDENTITY,
    );
    match variant {
        "airliner" => {
            let engines = if rng.below(2) == 0 { 1 } else { 2 };
            for s in [-1.0f32, 1.0] {
                for e in 0..engines {
                    let x = s * span * (0.15 + 0.15 * e as f32);
                    let z = -x.abs() * sweep + chord * 0.3;
                    b.rod(
                        "engine",
                        Vec3::new(x, -r * 0.8, z - chord * 0.5),
                        Vec3::new(x, -r * 0.8, z + chord * 0.4),
                        r * 0.45,
                        16,
                    );
                }
            }
        }
        "propeller" => {
            b.cylinder(
                "engine",
                Vec3::new(0.0, len / 2.0, 0.0),
                r * 0.6,
                r * 0.3,
                r * 0.5,
                12,
            );
            for i in 0..3 {
                let a = std::f32::consts::TAU * i as f32 / 3.0;
                b.oriented_box(
                    "propeller",
                    Vec3::new(0.0, 0.0, len / 2.0 + r * 0.2),
                    Vec3::new(r * 0.3, r * 4.0, r * 0.08),
                    Mat3::from_rotation_z(a),
                );
            }
        }
        _ => {}
    }
}

fn car(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    // Length along z (front +z), width along x.
    let (l, w) = (u(rng, 3.8, 4.8), u(rng, 1.6, 1.9));
    let (clear, body_h, cab_h) = match variant {
        "suv" => (u(rng, 0.3, 0.4), u(rng, 0.7, 0.9), u(rng, 0.6, 0.8)),
        "sports" => (u(rng, 0.12, 0.18), u(rng, 0.45, 0.55), u(rng, 0.3, 0.4)),
        _ => (u(rng, 0.18, 0.25), u(rng, 0.55, 0.7), u(rng, 0.45, 0.55)),
    };
    let wheel_r = u(rng, 0.3, 0.4) * if variant == "suv" { 1.15 } else { 1.0 };
    b.cuboid(
        "body",
        Vec3::new(0.0, clear + body_h / 2.0, 0.0),
        Vec3::new(w, body_h, l),
    );
    let (cab_len, cab_z) = match variant {
        "pickup" => (l * 0.3, l * 0.15),
        "sports" => (l * 0.35, -l * 0.05),
        _ => (l * u(rng, 0.45, 0.6), -l * 0.05),
    };
    // A cabin narrower at the roof.
    let y0 = clear + body_h;
    let (hw, hl) = (w * 0.47, cab_len / 2.0);
    let roof = u(rng, 0.7, 0.85);
    let v = vec![
        Vec3::new(-hw, y0, cab_z - hl),
        Vec3::new(hw, y0, cab_z - hl),
        Vec3::new(-hw, y0, cab_z + hl),
        Vec3::new(hw, y0, cab_z + hl),
        Vec3::new(-hw * 0.9, y0 + cab_h, cab_z - hl * roof),
        Vec3::new(hw * 0.9, y0 + cab_h, cab_z - hl * roof),
        Vec3::new(-hw * 0.9, y0 + cab_h, cab_z + hl * roof * 0.8),
        Vec3::new(hw * 0.9, y0 + cab_h, cab_z + hl * roof * 0.8),
    ];
    const F: [[u32; 3]; 12] = [
        [0, 1, 2],
        [1, 3, 2],
        [4, 6, 5],
        [5, 6, 7],
        [0, 4, 1],
        [1, 4, 5],
        [2, 3, 6],
        [3, 7, 6],
        [0, 2, 4],
        [2, 6, 4],
        [1, 5, 3],
        [3, 5, 7],
    ];
    b.add("cabin", &v, &F);
    if variant == "pickup" {
        b.cuboid(
            "bed",
            Vec3::new(0.0, y0 + 0.12, -l * 0.25),
            Vec3::new(w * 0.95, 0.24, l * 0.45),
        );
    }
    let axle = l * u(rng, 0.3, 0.36);
    for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let c = Vec3::new(sx * (w / 2.0 - 0.1), wheel_r, sz * axle);
        b.rod("wheel", c - Vec3::X * 0.12, c + Vec3::X * 0.12, wheel_r, 20);
    }
}

fn cabinet(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    let (w, h, d) = (u(rng, 0.5, 1.2), u(rng, 0.6, 1.8), u(rng, 0.35, 0.6));
    let legs = rng.below(2) == 0;
    let y0 = if legs { u(rng, 0.08, 0.18) } else { 0.0 };
    let t = 0.03;
    match variant {
        "open_shelves" => {
            for s in [-1.0, 1.0] {
                b.cuboid(
                    "side",
                    Vec3::new(s * (w / 2.0 - t / 2.0), y0 + h / 2.0, 0.0),
                    Vec3::new(t, h, d),
                );
            }
            b.cuboid(
                "back",
                Vec3::new(0.0, y0 + h / 2.0, -d / 2.0 + t / 2.0),
                Vec3::new(w, h, t),
            );
            let shelves = 2 + rng.below(4) as usize;
            for i in 0..=shelves {
                b.cuboid(
                    "shelf",
                    Vec3::new(0.0, y0 + t / 2.0 + (h - t) * i as f32 / shelves as f32, 0.0),
                    Vec3::new(w, t, d),
                );
            }
        }
        _ => {
            b.cuboid(
                "body",
                Vec3::new(0.0, y0 + h / 2.0, 0.0),
                Vec3::new(w, h, d),
            );
            if variant == "drawers" {
                let n = 2 + rng.below(4) as usize;
                for i in 0..n {
                    let ch = h / n as f32;
                    let y = y0 + ch * (i as f32 + 0.5);
                    b.cuboid(
                        "drawer",
                        Vec3::new(0.0, y, d / 2.0 + t / 2.0),
                        Vec3::new(w * 0.94, ch * 0.9, t),
                    );
                    b.cuboid(
                        "handle",
                        Vec3::new(0.0, y, d / 2.0 + t * 1.5),
                        Vec3::new(w * 0.2, 0.02, t),
                    );
                }
            } else {
                for s in [-1.0, 1.0] {
                    b.cuboid(
                        "door",
                        Vec3::new(s * w / 4.0, y0 + h / 2.0, d / 2.0 + t / 2.0),
                        Vec3::new(w / 2.0 * 0.96, h * 0.96, t),
                    );
                    b.cuboid(
                        "handle",
                        Vec3::new(s * w * 0.06, y0 + h / 2.0, d / 2.0 + t * 1.5),
                        Vec3::new(0.02, h * 0.15, t),
                    );
                }
            }
        }
    }
    if legs {
        b.corner_legs(w / 2.0 - 0.04, d / 2.0 - 0.04, y0, 0.04);
    }
}

/// A thin-walled open vessel: the outer surface from the `outer` profile (part
/// "outside"), then the rim and the same profile shrunk by the wall thickness (part
/// "inside").
fn vessel(b: &mut ShapeBuilder, base: Vec3, outer: &[(f32, f32)], wall: f32) {
    let mut outside: Vec<(f32, f32)> = vec![(0.0, outer[0].1)];
    outside.extend_from_slice(outer);
    b.lathe("outside", base, &outside, 32);
    let mut inside: Vec<(f32, f32)> = vec![outer[outer.len() - 1]];
    inside.extend(
        outer
            .iter()
            .rev()
            .map(|&(r, y)| ((r - wall).max(0.0), y.max(outer[0].1 + wall))),
    );
    inside.push((0.0, outer[0].1 + wall));
    b.lathe("inside", base, &inside, 32);
}

fn bowl(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    let r = u(rng, 0.5, 0.8);
    let (depth, foot) = match variant {
        "shallow_dish" => (r * u(rng, 0.15, 0.25), 0.0),
        "footed" => (r * u(rng, 0.4, 0.6), r * u(rng, 0.15, 0.3)),
        _ => (r * u(rng, 0.5, 0.8), 0.0),
    };
    let bottom = r * u(rng, 0.3, 0.5);
    let outer: Vec<(f32, f32)> = (0..=10)
        .map(|i| {
            let t = i as f32 / 10.0;
            (bottom + (r - bottom) * t.powf(0.6), foot + depth * t)
        })
        .collect();
    vessel(b, Vec3::ZERO, &outer, r * 0.04);
    if foot > 0.0 {
        b.cylinder("foot", Vec3::ZERO, bottom * 0.8, bottom * 0.5, foot, 32);
    }
}

fn bottle(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    let r = u(rng, 0.12, 0.2);
    let h = u(rng, 0.8, 1.2);
    let (body, shoulder, neck_r) = match variant {
        "wine" => (h * 0.55, h * 0.2, r * 0.3),
        "jug" => (h * 0.5, h * 0.15, r * 0.45),
        _ => (h * 0.65, h * 0.1, r * 0.45),
    };
    let neck_h = h - body - shoulder;
    let profile = [
        (0.0, 0.0),
        (r * 0.95, 0.0),
        (r, 0.02),
        (r, body),
        (r * 0.7, body + shoulder * 0.5),
        (neck_r, body + shoulder),
        (neck_r, body + shoulder + neck_h),
        (0.0, body + shoulder + neck_h),
    ];
    let r = if variant == "jug" { r * 1.6 } else { r };
    let profile: Vec<(f32, f32)> = profile
        .iter()
        .map(|&(pr, y)| {
            (
                if variant == "jug" && y <= body {
                    pr * 1.6
                } else {
                    pr
                },
                y,
            )
        })
        .collect();
    b.lathe("body", Vec3::ZERO, &profile, SEG);
    let top = profile[profile.len() - 1].1;
    b.cylinder(
        "cap",
        Vec3::new(0.0, top - neck_h * 0.2, 0.0),
        neck_r * 1.15,
        neck_r * 1.15,
        neck_h * 0.35,
        SEG,
    );
    if variant == "jug" {
        let path = arc(
            Vec3::new(r * 0.9, body * 0.6, 0.0),
            Vec3::Y,
            Vec3::X,
            body * 0.3,
            0.0,
            std::f32::consts::PI,
            10,
        );
        b.tube("handle", &path, r * 0.1, 10);
    }
}

fn mug(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    let r = u(rng, 0.3, 0.45);
    // Height against the diameter: a mug is about as tall as wide or taller, a cup lower.
    let h = 2.0
        * r
        * match variant {
            "wide_cup" => u(rng, 0.5, 0.7),
            _ => u(rng, 1.0, 1.4),
        };
    let top_r = if variant == "tapered" {
        r * u(rng, 1.15, 1.35)
    } else {
        r
    };
    let outer = [(r, 0.0), (top_r, h)];
    vessel(b, Vec3::ZERO, &outer, r * 0.08);
    let hr = h * u(rng, 0.25, 0.35);
    let centre = Vec3::new((r + top_r) / 2.0 + hr * 0.35, h * 0.5, 0.0);
    let path = arc(
        centre,
        Vec3::Y,
        Vec3::X,
        hr,
        -0.05,
        std::f32::consts::PI + 0.05,
        12,
    );
    let path: Vec<Vec3> = path
        .into_iter()
        .map(|p| Vec3::new(p.x.max(centre.x - hr * 0.3), p.y, p.z))
        .collect();
    b.tube("handle", &path, r * u(rng, 0.07, 0.11), 12);
}

fn teapot(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    let r = u(rng, 0.45, 0.6);
    let h = match variant {
        "tall" => r * u(rng, 1.6, 2.0),
        "squat" => r * u(rng, 0.8, 1.0),
        _ => r * u(rng, 1.1, 1.4),
    };
    b.ellipsoid(
        "body",
        Vec3::new(0.0, h / 2.0, 0.0),
        Vec3::new(r, h / 2.0, r),
        16,
        32,
    );
    b.cylinder(
        "lid",
        Vec3::new(0.0, h * 0.95, 0.0),
        r * 0.5,
        r * 0.35,
        h * 0.08,
        24,
    );
    b.ellipsoid(
        "lid",
        Vec3::new(0.0, h * 1.06, 0.0),
        Vec3::splat(r * 0.1),
        6,
        12,
    );
    let spout = [
        Vec3::new(r * 0.8, h * 0.35, 0.0),
        Vec3::new(r * 1.2, h * 0.5, 0.0),
        Vec3::new(r * 1.45, h * 0.8, 0.0),
    ];
    b.tube("spout", &spout, r * u(rng, 0.08, 0.12), 12);
    let path = arc(
        Vec3::new(-r * 1.0, h * 0.55, 0.0),
        Vec3::Y,
        -Vec3::X,
        h * 0.25,
        -0.2,
        std::f32::consts::PI + 0.2,
        12,
    );
    b.tube("handle", &path, r * 0.07, 12);
}

fn lotion_pump(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    let (r, h) = match variant {
        "tall_slim" => (u(rng, 0.15, 0.2), u(rng, 0.9, 1.2)),
        "squat" => (u(rng, 0.3, 0.4), u(rng, 0.4, 0.55)),
        _ => (u(rng, 0.22, 0.3), u(rng, 0.6, 0.8)),
    };
    let profile = [
        (0.0, 0.0),
        (r, 0.0),
        (r, h),
        (r * 0.6, h + r * 0.25),
        (r * 0.3, h + r * 0.3),
        (0.0, h + r * 0.3),
    ];
    b.lathe("bottle", Vec3::ZERO, &profile, SEG);
    let top = h + r * 0.3;
    let stem = u(rng, 0.1, 0.2);
    b.cylinder(
        "pump",
        Vec3::new(0.0, top, 0.0),
        r * 0.12,
        r * 0.12,
        stem,
        16,
    );
    let head_h = 0.06;
    b.cylinder(
        "pump",
        Vec3::new(0.0, top + stem, 0.0),
        r * 0.3,
        r * 0.28,
        head_h,
        16,
    );
    let reach = u(rng, 0.12, 0.2);
    b.rod(
        "nozzle",
        Vec3::new(0.0, top + stem + head_h * 0.6, 0.0),
        Vec3::new(reach, top + stem + head_h * 0.4, 0.0),
        0.02,
        10,
    );
}

fn camera(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    // Lens towards +z.
    let (w, h, d) = match variant {
        "compact" => (u(rng, 0.9, 1.1), u(rng, 0.55, 0.65), u(rng, 0.2, 0.3)),
        "instant" => (u(rng, 1.0, 1.2), u(rng, 0.8, 1.0), u(rng, 0.6, 0.8)),
        _ => (u(rng, 1.2, 1.4), u(rng, 0.8, 0.95), u(rng, 0.6, 0.75)),
    };
    b.cuboid("body", Vec3::new(0.0, h / 2.0, 0.0), Vec3::new(w, h, d));
    let (lens_r, lens_l, lens_x) = match variant {
        "compact" => (h * 0.3, d * 0.6, w * 0.1),
        "instant" => (h * 0.22, d * 0.3, 0.0),
        _ => (h * 0.32, d * u(rng, 0.8, 1.6), w * 0.05),
    };
    let lens_y = if variant == "instant" {
        h * 0.6
    } else {
        h * 0.45
    };
    b.rod(
        "lens",
        Vec3::new(lens_x, lens_y, d / 2.0),
        Vec3::new(lens_x, lens_y, d / 2.0 + lens_l),
        lens_r,
        32,
    );
    match variant {
        "dslr" => {
            b.cuboid(
                "viewfinder",
                Vec3::new(lens_x, h + h * 0.12, -d * 0.05),
                Vec3::new(w * 0.3, h * 0.25, d * 0.6),
            );
            b.cuboid(
                "grip",
                Vec3::new(-w * 0.42, h * 0.45, d * 0.55),
                Vec3::new(w * 0.16, h * 0.85, d * 0.3),
            );
        }
        "instant" => {
            b.cuboid(
                "flash",
                Vec3::new(w * 0.3, h * 0.85, d / 2.0 + 0.03),
                Vec3::new(w * 0.25, h * 0.15, 0.06),
            );
            b.cuboid(
                "slot",
                Vec3::new(0.0, h * 0.12, d / 2.0 + 0.02),
                Vec3::new(w * 0.7, h * 0.05, 0.04),
            );
        }
        _ => {
            b.cuboid(
                "flash",
                Vec3::new(-w * 0.3, h * 0.8, d / 2.0 + 0.01),
                Vec3::new(w * 0.15, h * 0.12, 0.02),
            );
            b.cylinder("button", Vec3::new(w * 0.3, h, 0.0), 0.05, 0.05, 0.04, 12);
        }
    }
}

fn lamp(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    let base_r = u(rng, 0.12, 0.2);
    let base_h = u(rng, 0.03, 0.06);
    b.cylinder("base", Vec3::ZERO, base_r, base_r * 0.9, base_h, SEG);
    let shade_h = u(rng, 0.15, 0.3);
    let top = match variant {
        "desk" => {
            // Two arm segments, the shade hanging at the end of the upper one, towards +x.
            let elbow = Vec3::new(u(rng, -0.1, 0.05), u(rng, 0.35, 0.5), 0.0);
            let head = elbow + Vec3::new(u(rng, 0.3, 0.45), u(rng, 0.0, 0.15), 0.0);
            b.rod("arm", Vec3::Y * base_h, elbow, 0.015, 10);
            b.rod("arm", elbow, head, 0.015, 10);
            let r = shade_h * u(rng, 0.6, 0.9);
            b.cylinder("shade", head - Vec3::Y * shade_h, r, r * 0.35, shade_h, SEG);
            return;
        }
        "floor" => {
            let pole_h = u(rng, 1.3, 1.8);
            b.rod(
                "pole",
                Vec3::Y * base_h,
                Vec3::Y * (base_h + pole_h),
                0.02,
                10,
            );
            base_h + pole_h
        }
        _ => {
            // A turned body: a vase-like profile on the base.
            let (pole_h, pole_r) = (u(rng, 0.3, 0.5), u(rng, 0.05, 0.1));
            let profile = [
                (0.0, 0.0),
                (pole_r, 0.0),
                (pole_r * u(rng, 1.2, 1.8), pole_h * 0.4),
                (pole_r * 0.4, pole_h),
                (0.0, pole_h),
            ];
            b.lathe("pole", Vec3::Y * base_h, &profile, SEG);
            base_h + pole_h
        }
    };
    // Floor and table lamps: the shade over the top of the pole.
    let r = shade_h * u(rng, 0.7, 1.1);
    b.cylinder(
        "shade",
        Vec3::new(0.0, top - shade_h * 0.3, 0.0),
        r,
        r * u(rng, 0.55, 0.8),
        shade_h,
        SEG,
    );
}

fn display(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    // The screen faces +z.
    let w = u(rng, 0.9, 1.3) * if variant == "tv" { 1.4 } else { 1.0 };
    let h = w * u(rng, 0.5, 0.65);
    let d = match variant {
        "all_in_one" => u(rng, 0.06, 0.1),
        _ => u(rng, 0.02, 0.05),
    };
    let lift = match variant {
        "tv" => u(rng, 0.05, 0.12),
        _ => u(rng, 0.15, 0.3),
    };
    let chin = if variant == "all_in_one" {
        h * u(rng, 0.12, 0.2)
    } else {
        0.0
    };
    b.cuboid(
        "screen",
        Vec3::new(0.0, lift + chin + h / 2.0, 0.0),
        Vec3::new(w, h, d),
    );
    if chin > 0.0 {
        b.cuboid(
            "chin",
            Vec3::new(0.0, lift + chin / 2.0, 0.0),
            Vec3::new(w, chin, d),
        );
    }
    match variant {
        "tv" => {
            for s in [-1.0, 1.0] {
                let x = s * w * u(rng, 0.3, 0.42);
                b.cuboid(
                    "stand",
                    Vec3::new(x, lift / 2.0 + 0.01, 0.0),
                    Vec3::new(0.04, lift + 0.02, 0.04),
                );
                b.cuboid("base", Vec3::new(x, 0.01, 0.0), Vec3::new(0.08, 0.02, 0.25));
            }
        }
        _ => {
            let foot = Vec3::new(w * u(rng, 0.3, 0.45), 0.02, u(rng, 0.2, 0.3));
            b.cuboid("base", Vec3::new(0.0, 0.01, -d), foot);
            b.oriented_box(
                "stand",
                Vec3::new(0.0, (lift + chin + h * 0.4) / 2.0, -d * 1.5),
                Vec3::new(w * 0.08, lift + chin + h * 0.4, 0.03),
                Mat3::from_rotation_x(-0.15),
            );
        }
    }
}

fn loudspeaker(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    // Drivers on the front, +z.
    let (w, h, d, drivers) = match variant {
        "tower" => (u(rng, 0.25, 0.35), u(rng, 0.9, 1.2), u(rng, 0.3, 0.4), 3),
        "cylinder" => (u(rng, 0.3, 0.4), u(rng, 0.5, 0.8), 0.0, 1),
        _ => (u(rng, 0.25, 0.35), u(rng, 0.4, 0.5), u(rng, 0.25, 0.35), 2),
    };
    if variant == "cylinder" {
        // A round enclosure with one driver firing upwards.
        let r = w / 2.0;
        b.cylinder("cabinet", Vec3::ZERO, r, r, h, SEG);
        b.cylinder("driver", Vec3::Y * h, r * 0.7, r * 0.5, h * 0.06, SEG);
        return;
    }
    let plinth = if variant == "tower" { 0.04 } else { 0.0 };
    if plinth > 0.0 {
        b.cuboid(
            "plinth",
            Vec3::new(0.0, plinth / 2.0, 0.0),
            Vec3::new(w * 1.2, plinth, d * 1.2),
        );
    }
    b.cuboid(
        "cabinet",
        Vec3::new(0.0, plinth + h / 2.0, 0.0),
        Vec3::new(w, h, d),
    );
    // Drivers from the top down, the tweeter smallest.
    for i in 0..drivers {
        let r = w * if i == 0 { 0.15 } else { u(rng, 0.3, 0.4) };
        let y = plinth + h * (1.0 - (i as f32 + 0.6) / (drivers as f32 + 0.3));
        let z = d / 2.0;
        b.rod(
            "driver",
            Vec3::new(0.0, y, z - 0.01),
            Vec3::new(0.0, y, z + 0.02),
            r,
            SEG,
        );
    }
}

fn watercraft(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    // Length along z (bow +z): a flat ellipsoid hull, the deck where its sides are at
    // 80% of the beam.
    let (l, w, hull_h) = match variant {
        "canoe" => (u(rng, 2.5, 3.5), u(rng, 0.5, 0.7), u(rng, 0.3, 0.4)),
        _ => (u(rng, 2.0, 3.0), u(rng, 0.8, 1.1), u(rng, 0.4, 0.6)),
    };
    b.ellipsoid(
        "hull",
        Vec3::new(0.0, hull_h / 2.0, 0.0),
        Vec3::new(w / 2.0, hull_h / 2.0, l / 2.0),
        12,
        32,
    );
    let deck_y = hull_h * 0.8;
    b.cuboid(
        "deck",
        Vec3::new(0.0, deck_y, 0.0),
        Vec3::new(w * 0.75, 0.03, l * 0.75),
    );
    match variant {
        "sailboat" => {
            let mast = l * u(rng, 0.6, 0.9);
            let foot = Vec3::new(0.0, deck_y, l * 0.1);
            b.rod("mast", foot, foot + Vec3::Y * mast, 0.03, 10);
            // A triangular sail aft of the mast, both faces.
            let v = [
                foot + Vec3::new(0.0, 0.15, -0.03),
                foot + Vec3::new(0.0, mast * 0.95, -0.03),
                foot + Vec3::new(0.0, 0.15, -l * u(rng, 0.3, 0.45)),
            ];
            b.add("sail", &v, &[[0, 1, 2], [0, 2, 1]]);
        }
        "motorboat" => {
            let cab = Vec3::new(w * 0.6, u(rng, 0.25, 0.4), l * u(rng, 0.2, 0.35));
            b.cuboid(
                "cabin",
                Vec3::new(0.0, deck_y + cab.y / 2.0, -l * 0.05),
                cab,
            );
        }
        _ => {}
    }
}

fn bench(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    // Long along x, the sitter facing +z.
    let (w, d) = (u(rng, 1.2, 2.0), u(rng, 0.35, 0.5));
    let seat_h = u(rng, 0.4, 0.5);
    match variant {
        "park" => {
            // Slats on two side frames, a slatted back leaning behind.
            let slats = 4;
            for i in 0..slats {
                let z = d * ((i as f32 + 0.5) / slats as f32 - 0.5);
                b.cuboid(
                    "seat",
                    Vec3::new(0.0, seat_h, z),
                    Vec3::new(w, 0.03, d / slats as f32 * 0.8),
                );
            }
            let back_h = u(rng, 0.3, 0.45);
            let lean = Mat3::from_rotation_x(-u(rng, 0.1, 0.3));
            for i in 0..2 {
                let y = seat_h + back_h * (0.35 + 0.45 * i as f32);
                b.oriented_box(
                    "back",
                    Vec3::new(0.0, y, -d / 2.0 - 0.03),
                    Vec3::new(w, back_h * 0.3, 0.03),
                    lean,
                );
            }
            for s in [-1.0, 1.0] {
                let x = s * (w / 2.0 - 0.08);
                b.cuboid(
                    "frame",
                    Vec3::new(x, seat_h / 2.0, 0.0),
                    Vec3::new(0.05, seat_h, d),
                );
                b.cuboid(
                    "frame",
                    Vec3::new(x, seat_h + back_h / 2.0, -d / 2.0 - 0.05),
                    Vec3::new(0.05, back_h, 0.05),
                );
            }
        }
        "backless" => {
            let t = u(rng, 0.04, 0.08);
            b.cuboid(
                "seat",
                Vec3::new(0.0, seat_h - t / 2.0, 0.0),
                Vec3::new(w, t, d),
            );
            b.corner_legs(w / 2.0 - 0.06, d / 2.0 - 0.04, seat_h - t, 0.05);
        }
        _ => {
            // A chest to sit on, with a low back.
            b.cuboid(
                "seat",
                Vec3::new(0.0, seat_h / 2.0, 0.0),
                Vec3::new(w, seat_h, d),
            );
            let back_h = u(rng, 0.2, 0.4);
            b.cuboid(
                "back",
                Vec3::new(0.0, seat_h + back_h / 2.0, -d / 2.0 + 0.03),
                Vec3::new(w, back_h, 0.06),
            );
        }
    }
}

fn rifle(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    // Along z, the muzzle at +z, the grip below the receiver.
    let body_l = u(rng, 0.25, 0.4);
    let body_h = u(rng, 0.08, 0.12);
    let barrel_l = u(rng, 0.4, 0.7) * if variant == "assault" { 0.7 } else { 1.0 };
    b.cuboid(
        "body",
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(0.07, body_h, body_l),
    );
    let front = body_l / 2.0;
    let barrel_r = u(rng, 0.01, 0.018);
    let barrels: &[f32] = if variant == "shotgun" {
        &[-1.0, 1.0]
    } else {
        &[0.0]
    };
    for &s in barrels {
        let a = Vec3::new(s * barrel_r, body_h * 0.2, front);
        b.rod("barrel", a, a + Vec3::Z * barrel_l, barrel_r, 10);
    }
    // The stock behind, dropping towards the shoulder.
    let stock_l = u(rng, 0.3, 0.45);
    let drop = u(rng, 0.03, 0.08);
    b.oriented_box(
        "stock",
        Vec3::new(0.0, -drop, -front - stock_l / 2.0),
        Vec3::new(0.06, body_h * u(rng, 1.2, 1.8), stock_l),
        Mat3::from_rotation_x(-drop / stock_l),
    );
    b.oriented_box(
        "grip",
        Vec3::new(0.0, -body_h, -front * 0.6),
        Vec3::new(0.05, body_h * 1.5, 0.05),
        Mat3::from_rotation_x(0.3),
    );
    match variant {
        "bolt_action" => {
            let r = u(rng, 0.02, 0.03);
            let y = body_h / 2.0 + r + 0.01;
            b.rod(
                "scope",
                Vec3::new(0.0, y, -front * 0.7),
                Vec3::new(0.0, y, front * u(rng, 0.9, 1.4)),
                r,
                10,
            );
        }
        "assault" => {
            let mag = u(rng, 0.12, 0.2);
            b.oriented_box(
                "magazine",
                Vec3::new(0.0, -body_h / 2.0 - mag / 2.0, front * 0.4),
                Vec3::new(0.05, mag, 0.07),
                Mat3::from_rotation_x(-0.25),
            );
            b.cuboid(
                "handguard",
                Vec3::new(0.0, body_h * 0.1, front + barrel_l * 0.3),
                Vec3::new(0.065, body_h * 0.8, barrel_l * 0.6),
            );
        }
        _ => {
            // The pump under the barrels.
            b.rod(
                "pump",
                Vec3::new(0.0, -barrel_r * 1.5, front + barrel_l * 0.2),
                Vec3::new(0.0, -barrel_r * 1.5, front + barrel_l * 0.5),
                barrel_r * 1.6,
                10,
            );
        }
    }
}

fn telephone(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    match variant {
        "desk" => {
            // A wedge-topped base with a keypad, the handset lying across it along x.
            let (w, d, h) = (u(rng, 0.4, 0.6), u(rng, 0.35, 0.5), u(rng, 0.1, 0.16));
            b.cuboid("base", Vec3::new(0.0, h / 2.0, 0.0), Vec3::new(w, h, d));
            b.oriented_box(
                "keypad",
                Vec3::new(0.0, h + 0.01, d * 0.2),
                Vec3::new(w * 0.5, 0.02, d * 0.4),
                Mat3::from_rotation_x(0.2),
            );
            let y = h + u(rng, 0.04, 0.06);
            let z = -d * 0.2;
            let half = w * u(rng, 0.45, 0.6);
            b.rod(
                "handset",
                Vec3::new(-half, y, z),
                Vec3::new(half, y, z),
                0.025,
                10,
            );
            for s in [-1.0, 1.0] {
                b.ellipsoid(
                    "handset",
                    Vec3::new(s * half, y, z),
                    Vec3::new(0.06, 0.04, 0.07),
                    6,
                    12,
                );
            }
        }
        "mobile" => {
            // A slab standing upright, the screen facing +z.
            let (w, h, t) = (u(rng, 0.3, 0.4), u(rng, 0.6, 0.8), u(rng, 0.03, 0.05));
            b.cuboid("body", Vec3::new(0.0, h / 2.0, 0.0), Vec3::new(w, h, t));
            b.cuboid(
                "screen",
                Vec3::new(0.0, h / 2.0, t / 2.0 + 0.003),
                Vec3::new(w * 0.9, h * 0.85, 0.006),
            );
            if rng.next_f64() < 0.5 {
                let r = w * 0.1;
                b.rod(
                    "camera",
                    Vec3::new(w * 0.25, h * 0.88, -t / 2.0),
                    Vec3::new(w * 0.25, h * 0.88, -t / 2.0 - 0.015),
                    r,
                    12,
                );
            }
        }
        _ => {
            // Two halves hinged at the bottom of the upper one, opened by an angle.
            let (w, h, t) = (u(rng, 0.25, 0.35), u(rng, 0.35, 0.45), u(rng, 0.03, 0.05));
            b.cuboid("keypad", Vec3::new(0.0, h / 2.0, 0.0), Vec3::new(w, h, t));
            let open = u(rng, 0.2, 0.5);
            let r = Mat3::from_rotation_x(-open);
            let hinge = Vec3::new(0.0, h, -t / 2.0);
            b.oriented_box(
                "screen",
                hinge + r * Vec3::new(0.0, h / 2.0, -t / 2.0),
                Vec3::new(w, h, t),
                r,
            );
            // A stub antenna on the upper half's top edge.
            let foot = hinge + r * Vec3::new(w * 0.35, h, -t / 2.0);
            let len = u(rng, 0.1, 0.2);
            b.rod("antenna", foot, foot + r * Vec3::Y * len, 0.012, 8);
        }
    }
}

fn faucet(b: &mut ShapeBuilder, rng: &mut Rng, variant: &str) {
    // Standing on a plate, the spout reaching towards +z.
    let plate = Vec3::new(u(rng, 0.15, 0.25), 0.02, u(rng, 0.1, 0.18));
    let wide = variant == "two_handle";
    let plate = if wide {
        plate * Vec3::new(2.5, 1.0, 1.0)
    } else {
        plate
    };
    b.cuboid("base", Vec3::new(0.0, plate.y / 2.0, 0.0), plate);
    let body_r = u(rng, 0.035, 0.055);
    let body_h = match variant {
        "gooseneck" => u(rng, 0.2, 0.35),
        _ => u(rng, 0.12, 0.22),
    };
    b.cylinder("body", Vec3::Y * plate.y, body_r, body_r, body_h, SEG);
    let top = plate.y + body_h;
    let reach = u(rng, 0.15, 0.3);
    let spout: Vec<Vec3> = match variant {
        "gooseneck" => {
            // A half circle over the top, falling to the outlet.
            let r = reach / 2.0;
            arc(
                Vec3::new(0.0, top, r),
                Vec3::new(0.0, 0.0, -1.0),
                Vec3::Y,
                r,
                0.0,
                std::f32::consts::PI,
                10,
            )
            .into_iter()
            .chain([Vec3::new(0.0, top - u(rng, 0.05, 0.12), reach)])
            .collect()
        }
        _ => {
            let y = top - body_h * u(rng, 0.15, 0.35);
            vec![
                Vec3::new(0.0, y, 0.0),
                Vec3::new(0.0, y + 0.02, reach * 0.8),
                Vec3::new(0.0, y - 0.03, reach),
            ]
        }
    };
    b.tube("spout", &spout, body_r * 0.45, 12);
    match variant {
        "two_handle" => {
            for s in [-1.0, 1.0] {
                let x = s * plate.x * 0.35;
                b.cylinder("handle", Vec3::new(x, plate.y, 0.0), 0.03, 0.025, 0.06, 12);
                b.rod(
                    "handle",
                    Vec3::new(x, plate.y + 0.06, 0.0),
                    Vec3::new(x + s * 0.05, plate.y + 0.07, 0.0),
                    0.012,
                    8,
                );
            }
        }
        _ => {
            // A lever on top, pointing back.
            let l = u(rng, 0.08, 0.14);
            b.rod(
                "handle",
                Vec3::new(0.0, top, 0.0),
                Vec3::new(0.0, top + l * 0.4, -l),
                0.012,
                8,
            );
        }
    }
}
