//! Grasps (feature `grasp`): point contacts with Coulomb friction, their transfer onto a
//! deformed template, and their quality — a force-closure test and the Ferrari-Canny
//! epsilon, with each friction cone an exact second-order cone (solved by clarabel).
//!
//! Conventions: a contact's `normal` is the unit *inward* normal, the direction in which
//! the finger pushes on the object. The wrench of a force `f` at `p` is
//! `[f, (p - c) x f / rho]`, with `c` the object's centre and `rho` the torque scale (by
//! default the object's radius: the largest distance of its points from `c`), so forces
//! and torques are in the same units. The grasp wrench space is the L1 one of Ferrari
//! and Canny: the convex hull of the wrenches of unit normal force at every contact.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
    SupportedConeT::{NonnegativeConeT, SecondOrderConeT, ZeroConeT},
};
use nalgebra::{Matrix3, Matrix6, SymmetricEigen};

use crate::Vec3;
use crate::error::{Error, Result};
use crate::rng::Rng;

/// One point contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// Where the finger touches, canonical units.
    pub position: Vec3,
    /// Unit inward normal (the direction of the normal force on the object).
    pub normal: Vec3,
}

/// A grasp: contacts sharing one friction coefficient.
#[derive(Clone, Debug, PartialEq)]
pub struct Grasp {
    /// The contacts.
    pub contacts: Vec<Contact>,
    /// Coulomb friction coefficient mu (tangential force at most mu x normal force).
    pub friction: f64,
    /// The torque scale rho, when the grasp fixes it (else the object's radius).
    pub torque_scale: Option<f64>,
}

impl Grasp {
    /// The grasp moved by the rigid transform `pose` (`p -> rotation p + translation`):
    /// positions moved, normals turned, e.g. into a camera frame by camera_from_object.
    pub fn moved_by(&self, pose: &crate::render::camera::Pose) -> Grasp {
        Grasp {
            contacts: self
                .contacts
                .iter()
                .map(|c| Contact {
                    position: pose.apply(c.position),
                    normal: pose.rotation * c.normal,
                })
                .collect(),
            ..self.clone()
        }
    }
}

/// The frame in which wrenches are measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WrenchFrame {
    /// The object's centre (torques are taken about it).
    pub center: Vec3,
    /// The torque scale rho (a length, canonical units; torques are divided by it).
    pub torque_scale: f64,
}

impl WrenchFrame {
    /// The centroid of `points` and their largest distance from it.
    pub fn of_points(points: &[Vec3]) -> Result<WrenchFrame> {
        crate::error::check_finite("object points", points)?;
        if points.is_empty() {
            return Err(Error::invalid("object points", "no points"));
        }
        let sum = points.iter().fold([0f64; 3], |s, p| {
            [s[0] + p.x as f64, s[1] + p.y as f64, s[2] + p.z as f64]
        });
        let n = points.len() as f64;
        let c = Vec3::new(
            (sum[0] / n) as f32,
            (sum[1] / n) as f32,
            (sum[2] / n) as f32,
        );
        let radius = points.iter().map(|p| p.distance(c)).fold(0f32, f32::max) as f64;
        if radius <= 0.0 {
            return Err(Error::invalid("object points", "all points coincide"));
        }
        Ok(WrenchFrame {
            center: c,
            torque_scale: radius,
        })
    }

    /// The frame of `grasp` on the object sampled by `points`: their centroid, and the
    /// grasp's own torque scale when it has one, else the object's radius.
    pub fn for_grasp(grasp: &Grasp, points: &[Vec3]) -> Result<WrenchFrame> {
        let frame = WrenchFrame::of_points(points)?;
        Ok(WrenchFrame {
            torque_scale: grasp.torque_scale.unwrap_or(frame.torque_scale),
            ..frame
        })
    }
}

/// The force-closure test.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "io", derive(serde::Serialize))]
pub struct Closure {
    /// Whether every wrench can be resisted.
    pub force_closure: bool,
    /// The rank of the grasp map (6 is needed).
    pub rank: usize,
    /// The largest s such that forces with zero net wrench and total normal force 1 stay
    /// in their cones when s times the normal is taken off (`|f_t| <= mu (f_n - s)`,
    /// `f_n >= s`); `None` when no forces with zero net
    /// wrench exist at all. Closure needs s > 0.
    pub margin: Option<f64>,
}

/// The Ferrari-Canny quality.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "io", derive(serde::Serialize))]
pub struct Epsilon {
    /// The radius of the largest ball about the origin inside the grasp wrench space
    /// (0 without force closure).
    pub epsilon: f64,
    /// The unit wrench direction of the weakest resistance.
    pub direction: [f64; 6],
    /// The radial extent of the wrench space along `direction` from the radial SOCP:
    /// equal to `epsilon` (up to the solver's tolerance) at a true nearest boundary
    /// point; both bound the exact epsilon from above.
    pub radial: f64,
}

/// The grasp's quality: closure and epsilon.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "io", derive(serde::Serialize))]
pub struct Quality {
    /// The force-closure test.
    pub closure: Closure,
    /// The Ferrari-Canny epsilon.
    pub epsilon: Epsilon,
}

/// How the friction cones are modelled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cones {
    /// Exact second-order cones.
    Exact,
    /// Each cone by the pyramid of its `k` edges (inscribed: an under-estimate).
    Inscribed(usize),
    /// Each cone by the `k`-sided pyramid around it (circumscribed: an over-estimate).
    Circumscribed(usize),
}

/// Settings of the epsilon search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpsilonOptions {
    /// Random start directions on the unit sphere of wrench space (plus the 12 axes).
    pub directions: usize,
    /// How many of the best start directions are refined.
    pub refine: usize,
    /// Seed of the start directions.
    pub seed: u64,
}

impl Default for EpsilonOptions {
    fn default() -> Self {
        EpsilonOptions {
            directions: 4096,
            refine: 12,
            seed: 0,
        }
    }
}

/// Per-contact data in the wrench frame (f64).
struct Prepared {
    /// Contact points relative to the centre, divided by rho.
    r: Vec<[f64; 3]>,
    /// Inward normals, tangent bases.
    n: Vec<[f64; 3]>,
    t1: Vec<[f64; 3]>,
    t2: Vec<[f64; 3]>,
    mu: f64,
}

fn v64(v: Vec3) -> [f64; 3] {
    [v.x as f64, v.y as f64, v.z as f64]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn unit(a: [f64; 3]) -> [f64; 3] {
    let l = dot(&a, &a).sqrt();
    [a[0] / l, a[1] / l, a[2] / l]
}

impl Prepared {
    fn new(grasp: &Grasp, frame: &WrenchFrame) -> Result<Prepared> {
        if grasp.contacts.is_empty() {
            return Err(Error::invalid("grasp", "has no contacts"));
        }
        if !(grasp.friction.is_finite() && grasp.friction >= 0.0) {
            return Err(Error::invalid(
                "grasp friction",
                format!("{}: must be finite and >= 0", grasp.friction),
            ));
        }
        if !(frame.torque_scale.is_finite() && frame.torque_scale > 0.0) {
            return Err(Error::invalid(
                "torque scale",
                format!("{}: must be finite and > 0", frame.torque_scale),
            ));
        }
        let c = v64(frame.center);
        let mut p = Prepared {
            r: Vec::new(),
            n: Vec::new(),
            t1: Vec::new(),
            t2: Vec::new(),
            mu: grasp.friction,
        };
        for (i, contact) in grasp.contacts.iter().enumerate() {
            let (pos, n) = (v64(contact.position), v64(contact.normal));
            let len = dot(&n, &n).sqrt();
            if !pos.iter().chain(&n).all(|v| v.is_finite()) || len < 1e-6 {
                return Err(Error::invalid(
                    format!("contact {i}"),
                    "needs a finite position and a non-zero finite normal",
                ));
            }
            let n = unit(n);
            // Any unit vector orthogonal to n, then the third axis.
            let helper = if n[0].abs() < 0.9 {
                [1.0, 0.0, 0.0]
            } else {
                [0.0, 1.0, 0.0]
            };
            let t1 = unit(cross(n, helper));
            let t2 = cross(n, t1);
            let rho = frame.torque_scale;
            p.r.push([
                (pos[0] - c[0]) / rho,
                (pos[1] - c[1]) / rho,
                (pos[2] - c[2]) / rho,
            ]);
            p.n.push(n);
            p.t1.push(t1);
            p.t2.push(t2);
        }
        Ok(p)
    }

    fn len(&self) -> usize {
        self.n.len()
    }

    /// The wrench of force `f` at contact `i`.
    fn wrench(&self, i: usize, f: [f64; 3]) -> [f64; 6] {
        let t = cross(self.r[i], f);
        [f[0], f[1], f[2], t[0], t[1], t[2]]
    }

    /// `G_i^T u`: the force at contact i whose work against wrench direction u is
    /// `u . G_i f = (G_i^T u) . f`.
    fn dual(&self, i: usize, u: &[f64; 6]) -> [f64; 3] {
        // u . [f, r x f] = u_f . f + u_t . (r x f) = (u_f + r x u_t)... with
        // u_t . (r x f) = f . (u_t x r).
        let ut = [u[3], u[4], u[5]];
        let m = cross(ut, self.r[i]);
        [u[0] + m[0], u[1] + m[1], u[2] + m[2]]
    }

    /// The edges of contact i's pyramid: unit normal force plus `mu_k` times k tangent
    /// directions.
    fn edges(&self, i: usize, k: usize, mu_k: f64) -> Vec<[f64; 3]> {
        (0..k)
            .map(|j| {
                let a = std::f64::consts::TAU * j as f64 / k as f64;
                let (s, c) = a.sin_cos();
                std::array::from_fn(|d| {
                    self.n[i][d] + mu_k * (c * self.t1[i][d] + s * self.t2[i][d])
                })
            })
            .collect()
    }

    /// The support function of the wrench space in direction `u` (any length).
    fn support(&self, u: &[f64; 6], cones: Cones) -> f64 {
        (0..self.len())
            .map(|i| {
                let g = self.dual(i, u);
                match cones {
                    Cones::Exact => {
                        let (gt1, gt2) = (dot(&g, &self.t1[i]), dot(&g, &self.t2[i]));
                        dot(&g, &self.n[i]) + self.mu * (gt1 * gt1 + gt2 * gt2).sqrt()
                    }
                    Cones::Inscribed(k) | Cones::Circumscribed(k) => self
                        .edges(i, k, pyramid_mu(self.mu, cones))
                        .iter()
                        .map(|e| dot(&g, e))
                        .fold(f64::NEG_INFINITY, f64::max),
                }
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The rank of the grasp map on the span of the cones (all forces with friction,
    /// the normals only without).
    fn rank(&self) -> usize {
        let mut ggt = Matrix6::<f64>::zeros();
        for i in 0..self.len() {
            let spanned = if self.mu > 0.0 {
                vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            } else {
                vec![self.n[i]]
            };
            for f in spanned {
                let w = nalgebra::Vector6::from_column_slice(&self.wrench(i, f));
                ggt += w * w.transpose();
            }
        }
        let eig = SymmetricEigen::new(ggt).eigenvalues;
        let top = eig.iter().fold(0f64, |a, &b| a.max(b));
        eig.iter().filter(|&&e| e > 1e-10 * top.max(1e-300)).count()
    }
}

/// An orthonormal basis of the wrenches spanned by the force columns: the eigenvectors
/// of `sum_c w_c w_c^T` whose eigenvalues are above 1e-10 of the largest.
fn wrench_basis(columns: &[(usize, usize, [f64; 6], f64)]) -> Vec<[f64; 6]> {
    let mut gram = Matrix6::<f64>::zeros();
    for &(_, _, w, _) in columns {
        let w = nalgebra::Vector6::from_column_slice(&w);
        gram += w * w.transpose();
    }
    let eig = SymmetricEigen::new(gram);
    let top = eig.eigenvalues.iter().fold(0f64, |a, &b| a.max(b));
    (0..6)
        .filter(|&k| eig.eigenvalues[k] > 1e-10 * top.max(1e-300))
        .map(|k| std::array::from_fn(|d| eig.eigenvectors[(d, k)]))
        .collect()
}

/// The friction coefficient of a pyramid's edges.
fn pyramid_mu(mu: f64, cones: Cones) -> f64 {
    match cones {
        Cones::Circumscribed(k) => mu / (std::f64::consts::PI / k as f64).cos(),
        _ => mu,
    }
}

fn check_cones(cones: Cones) -> Result<()> {
    match cones {
        Cones::Inscribed(k) | Cones::Circumscribed(k) if k < 3 => Err(Error::invalid(
            "friction pyramid",
            format!("{k} edges: at least 3 are needed"),
        )),
        _ => Ok(()),
    }
}

/// A conic program `min q.x  s.t.  A x + s = b, s in cones`, assembled row by row.
struct Program {
    columns: usize,
    rows: Vec<(Vec<(usize, f64)>, f64)>,
    cones: Vec<SupportedConeT<f64>>,
}

impl Program {
    fn new(columns: usize) -> Program {
        Program {
            columns,
            rows: Vec::new(),
            cones: Vec::new(),
        }
    }

    /// Rows of one cone: each row is `(a, b)` with slack `b - a.x`.
    fn push(&mut self, cone: SupportedConeT<f64>, rows: Vec<(Vec<(usize, f64)>, f64)>) {
        self.rows.extend(rows);
        self.cones.push(cone);
    }

    /// Solves `min q.x`; the primal solution and the duals of the rows, or `None` when
    /// the program is infeasible.
    fn solve(&self, q: &[f64]) -> Result<Option<(Vec<f64>, Vec<f64>)>> {
        let (mut ii, mut jj, mut vv) = (Vec::new(), Vec::new(), Vec::new());
        for (r, (row, _)) in self.rows.iter().enumerate() {
            for &(c, v) in row {
                ii.push(r);
                jj.push(c);
                vv.push(v);
            }
        }
        let a = CscMatrix::new_from_triplets(self.rows.len(), self.columns, ii, jj, vv);
        let p = CscMatrix::zeros((self.columns, self.columns));
        let b: Vec<f64> = self.rows.iter().map(|r| r.1).collect();
        let settings = DefaultSettings {
            verbose: false,
            ..DefaultSettings::default()
        };
        let mut solver = DefaultSolver::new(&p, q, &a, &b, &self.cones, settings)
            .map_err(|e| Error::invalid("grasp program", format!("{e:?}")))?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                Ok(Some((solver.solution.x.clone(), solver.solution.z.clone())))
            }
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Ok(None),
            s => Err(Error::invalid("grasp program", format!("clarabel: {s:?}"))),
        }
    }
}

/// The force variables of contact i (3 columns, or k pyramid weights) and their wrench
/// coefficients: column `col`, wrench per unit of it.
fn force_columns(p: &Prepared, cones: Cones) -> Vec<(usize, usize, [f64; 6], f64)> {
    // (contact, column, wrench per unit, normal force per unit)
    let mut out = Vec::new();
    let mut col = 0;
    for i in 0..p.len() {
        match cones {
            Cones::Exact => {
                for axis in 0..3 {
                    let mut f = [0.0; 3];
                    f[axis] = 1.0;
                    out.push((i, col, p.wrench(i, f), p.n[i][axis]));
                    col += 1;
                }
            }
            Cones::Inscribed(k) | Cones::Circumscribed(k) => {
                for e in p.edges(i, k, pyramid_mu(p.mu, cones)) {
                    out.push((i, col, p.wrench(i, e), 1.0));
                    col += 1;
                }
            }
        }
    }
    out
}

/// Adds the friction constraints (margin column `margin`, or none) to `prog`.
fn friction_constraints(
    prog: &mut Program,
    p: &Prepared,
    cones: Cones,
    columns: &[(usize, usize, [f64; 6], f64)],
    margin: Option<usize>,
) {
    match cones {
        Cones::Exact => {
            for i in 0..p.len() {
                let c0 = 3 * i;
                // f - s n stays in the cone: (mu (n.f - s), t1.f, t2.f) in SOC(3), and
                // n.f - s >= 0 (implied when mu > 0; the whole condition when mu = 0).
                let normal = |scale: f64| {
                    let mut row: Vec<(usize, f64)> =
                        (0..3).map(|a| (c0 + a, -scale * p.n[i][a])).collect();
                    if let Some(m) = margin {
                        row.push((m, scale));
                    }
                    row
                };
                let rows = vec![
                    (normal(p.mu), 0.0),
                    ((0..3).map(|a| (c0 + a, -p.t1[i][a])).collect(), 0.0),
                    ((0..3).map(|a| (c0 + a, -p.t2[i][a])).collect(), 0.0),
                ];
                prog.push(SecondOrderConeT(3), rows);
                prog.push(NonnegativeConeT(1), vec![(normal(1.0), 0.0)]);
            }
        }
        Cones::Inscribed(_) | Cones::Circumscribed(_) => {
            // slack = lambda - s >= 0.
            let rows = columns
                .iter()
                .map(|&(_, c, _, _)| {
                    let mut row = vec![(c, -1.0)];
                    if let Some(m) = margin {
                        row.push((m, 1.0));
                    }
                    (row, 0.0)
                })
                .collect::<Vec<_>>();
            prog.push(NonnegativeConeT(rows.len()), rows);
        }
    }
}

/// The force-closure test with the given cone model: maximise the margin s of forces
/// with zero net wrench and total normal force 1 (an SOCP, or an LP for pyramids), and
/// check the grasp map's rank.
pub fn force_closure_with(grasp: &Grasp, frame: &WrenchFrame, cones: Cones) -> Result<Closure> {
    check_cones(cones)?;
    let p = Prepared::new(grasp, frame)?;
    let columns = force_columns(&p, cones);
    let s = columns.len();
    let mut prog = Program::new(s + 1);
    // Zero net wrench, written on a basis of the wrenches the forces span (six redundant
    // rows stall the interior-point solver on grasps of rank below 6), and unit total
    // normal force.
    let mut rows: Vec<(Vec<(usize, f64)>, f64)> = wrench_basis(&columns)
        .into_iter()
        .map(|b| {
            let row = columns.iter().map(|&(_, c, w, _)| (c, dot(&b, &w)));
            (row.collect(), 0.0)
        })
        .collect();
    rows.push((
        columns.iter().map(|&(_, c, _, fn_)| (c, fn_)).collect(),
        1.0,
    ));
    prog.push(ZeroConeT(rows.len()), rows);
    friction_constraints(&mut prog, &p, cones, &columns, Some(s));
    // s <= 1 keeps the program bounded when the friction is 0 and no force is needed.
    prog.push(NonnegativeConeT(1), vec![(vec![(s, 1.0)], 1.0)]);
    let mut q = vec![0.0; s + 1];
    q[s] = -1.0;
    let margin = prog.solve(&q)?.map(|(x, _)| x[s]);
    let rank = p.rank();
    Ok(Closure {
        force_closure: rank == 6 && margin.is_some_and(|m| m > 1e-7),
        rank,
        margin,
    })
}

/// The force-closure test with exact friction cones.
pub fn force_closure(grasp: &Grasp, frame: &WrenchFrame) -> Result<Closure> {
    force_closure_with(grasp, frame, Cones::Exact)
}

/// The support function of the wrench space in direction `u`, solved as a conic program
/// (`max u.w` over the wrench space) instead of in closed form; for tests.
pub fn support_program(
    grasp: &Grasp,
    frame: &WrenchFrame,
    u: [f64; 6],
    cones: Cones,
) -> Result<f64> {
    check_cones(cones)?;
    let p = Prepared::new(grasp, frame)?;
    let columns = force_columns(&p, cones);
    let mut prog = Program::new(columns.len());
    unit_force_budget(&mut prog, &p, cones, &columns);
    let q: Vec<f64> = columns.iter().map(|&(_, _, w, _)| -dot(&u, &w)).collect();
    let (x, _) = prog
        .solve(&q)?
        .ok_or_else(|| Error::invalid("grasp program", "the wrench space is empty"))?;
    Ok(columns.iter().map(|&(_, c, w, _)| dot(&u, &w) * x[c]).sum())
}

/// The support function in closed form: `max_i (G_i^T u) . n_i + mu |P_i G_i^T u|`.
pub fn support(grasp: &Grasp, frame: &WrenchFrame, u: [f64; 6], cones: Cones) -> Result<f64> {
    check_cones(cones)?;
    Ok(Prepared::new(grasp, frame)?.support(&u, cones))
}

/// Friction constraints plus the L1 budget `sum_i f_n,i <= 1`.
fn unit_force_budget(
    prog: &mut Program,
    p: &Prepared,
    cones: Cones,
    columns: &[(usize, usize, [f64; 6], f64)],
) {
    friction_constraints(prog, p, cones, columns, None);
    prog.push(
        NonnegativeConeT(1),
        vec![(
            columns.iter().map(|&(_, c, _, fn_)| (c, fn_)).collect(),
            1.0,
        )],
    );
}

/// The radial extent `r = max {t : t d in W}` of the wrench space along unit `d`, and
/// the unit normal of a plane supporting W at `r d` (the duals of `t d = sum w x`).
fn radial(p: &Prepared, cones: Cones, d: &[f64; 6]) -> Result<(f64, [f64; 6])> {
    let columns = force_columns(p, cones);
    let t = columns.len();
    let mut prog = Program::new(t + 1);
    // t d - sum w x = 0.
    let rows = (0..6)
        .map(|k| {
            let mut row: Vec<(usize, f64)> =
                columns.iter().map(|&(_, c, w, _)| (c, -w[k])).collect();
            row.push((t, d[k]));
            (row, 0.0)
        })
        .collect();
    prog.push(ZeroConeT(6), rows);
    unit_force_budget(&mut prog, p, cones, &columns);
    let mut q = vec![0.0; t + 1];
    q[t] = -1.0;
    Ok(match prog.solve(&q)? {
        Some((x, z)) => {
            let y: [f64; 6] = std::array::from_fn(|k| z[k]);
            let normal = if dot(&y, &y) > 0.0 {
                normalized6(y)
            } else {
                *d
            };
            (x[t], normal)
        }
        None => (0.0, *d),
    })
}

/// From `u`, moves to the normal of the plane supporting the wrench space where the ray
/// along `u` leaves it, while that lowers the support function: at a nearest boundary
/// point the ray and the normal agree. Returns the best direction, its support value
/// and the radial extent along it.
fn polish(p: &Prepared, cones: Cones, start: [f64; 6]) -> Result<([f64; 6], f64, f64)> {
    let mut u = start;
    let mut h = p.support(&u, cones);
    let (mut r, mut normal) = radial(p, cones, &u)?;
    for _ in 0..30 {
        let hn = p.support(&normal, cones);
        if hn >= h - 1e-12 * h.abs().max(1e-12) {
            break;
        }
        u = normal;
        h = hn;
        (r, normal) = radial(p, cones, &u)?;
    }
    Ok((u, h, r))
}

fn normalized6(u: [f64; 6]) -> [f64; 6] {
    let l = dot(&u, &u).sqrt();
    u.map(|v| v / l)
}

/// The minimum of the support function over the unit sphere, from `start`: a pattern
/// search over the tangent axes and random tangent directions with a shrinking step.
fn descend(p: &Prepared, cones: Cones, start: [f64; 6], rng: &mut Rng) -> ([f64; 6], f64) {
    let (mut u, mut h) = (start, p.support(&start, cones));
    let mut step = 0.25;
    while step > 1e-9 {
        let mut improved = false;
        let mut moves: Vec<[f64; 6]> = (0..6)
            .flat_map(|a| {
                let mut e = [0.0; 6];
                e[a] = 1.0;
                [e, e.map(|v| -v)]
            })
            .collect();
        moves.extend((0..12).map(|_| std::array::from_fn(|_| rng.normal())));
        for m in moves {
            let c = normalized6(std::array::from_fn(|k| u[k] + step * m[k]));
            let hc = p.support(&c, cones);
            if hc < h {
                (u, h, improved) = (c, hc, true);
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    (u, h)
}

/// The Ferrari-Canny epsilon with the given cone model: `min_{|u| = 1} h(u)` of the
/// support function h, found from the best of many start directions by a local search
/// on h, then polished with the radial conic program ([`Epsilon::radial`] is its value
/// along the minimiser); 0 without force closure.
pub fn epsilon_with(
    grasp: &Grasp,
    frame: &WrenchFrame,
    cones: Cones,
    options: EpsilonOptions,
) -> Result<Epsilon> {
    Ok(quality_with(grasp, frame, cones, options)?.epsilon)
}

/// Force closure and the Ferrari-Canny epsilon with the given cone model (the closure
/// program solved once for both).
pub fn quality_with(
    grasp: &Grasp,
    frame: &WrenchFrame,
    cones: Cones,
    options: EpsilonOptions,
) -> Result<Quality> {
    let closure = force_closure_with(grasp, frame, cones)?;
    let p = Prepared::new(grasp, frame)?;
    Ok(Quality {
        closure,
        epsilon: epsilon_of(&p, cones, options, closure.force_closure)?,
    })
}

/// The epsilon search of [`epsilon_with`] on a prepared grasp, `closed` its closure.
fn epsilon_of(
    p: &Prepared,
    cones: Cones,
    options: EpsilonOptions,
    closed: bool,
) -> Result<Epsilon> {
    let mut rng = Rng::new(options.seed);
    let mut starts: Vec<[f64; 6]> = (0..12)
        .map(|a| {
            let mut e = [0.0; 6];
            e[a % 6] = if a < 6 { 1.0 } else { -1.0 };
            e
        })
        .collect();
    starts.extend(
        (0..options.directions).map(|_| normalized6(std::array::from_fn(|_| rng.normal()))),
    );
    let mut scored: Vec<(f64, [f64; 6])> = starts
        .into_iter()
        .map(|u| (p.support(&u, cones), u))
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    if !closed {
        return Ok(Epsilon {
            epsilon: 0.0,
            direction: scored[0].1,
            radial: 0.0,
        });
    }
    let mut best = (scored[0].1, f64::INFINITY, f64::INFINITY);
    for &(_, u) in scored.iter().take(options.refine.max(1)) {
        let (u, _) = descend(p, cones, u, &mut rng);
        let (u, h, r) = polish(p, cones, u)?;
        if h < best.1 {
            best = (u, h, r);
        }
    }
    Ok(Epsilon {
        epsilon: best.1.max(0.0),
        direction: best.0,
        radial: best.2,
    })
}

/// Force closure and the Ferrari-Canny epsilon with exact friction cones.
pub fn quality(grasp: &Grasp, frame: &WrenchFrame) -> Result<Quality> {
    quality_with(grasp, frame, Cones::Exact, EpsilonOptions::default())
}

/// A grasp moved onto a deformed template: each contact snaps to its nearest template
/// point and takes that point's deformed position; its normal is re-estimated on
/// `surface` (the deformed points, or a target cloud) as the normal of the plane fitted
/// to the `neighbors` nearest points there, turned to agree with the template normal.
pub fn transfer(
    grasp: &Grasp,
    template: &[Vec3],
    deformed: &[Vec3],
    surface: &[Vec3],
    neighbors: usize,
) -> Result<Grasp> {
    let named: Vec<(String, Vec3)> = grasp
        .contacts
        .iter()
        .enumerate()
        .map(|(i, c)| (i.to_string(), c.position))
        .collect();
    let moved = crate::geometry::transfer::keypoints(&named, template, deformed)?;
    let at: Vec<Vec3> = moved.iter().map(|m| m.2).collect();
    let like: Vec<Vec3> = grasp.contacts.iter().map(|c| c.normal).collect();
    let normals = normals_at(surface, &at, &like, neighbors)?;
    let contacts = at
        .into_iter()
        .zip(normals)
        .map(|(position, normal)| Contact { position, normal })
        .collect();
    Ok(Grasp {
        contacts,
        ..grasp.clone()
    })
}

/// The unit normal of `surface` at each point of `at`: the normal of the plane fitted to
/// its `neighbors` nearest surface points (at least 3), turned to agree with `like`.
pub fn normals_at(
    surface: &[Vec3],
    at: &[Vec3],
    like: &[Vec3],
    neighbors: usize,
) -> Result<Vec<Vec3>> {
    if like.len() != at.len() {
        return Err(Error::invalid(
            "reference normals",
            format!("{} for {} points", like.len(), at.len()),
        ));
    }
    let k = neighbors.clamp(3, surface.len().max(3));
    let near = crate::geometry::neighbors::knn(surface, at, k)?;
    Ok(like
        .iter()
        .enumerate()
        .map(|(i, &reference)| {
            let idx = &near.indices[i * k..(i + 1) * k];
            let normal = plane_normal(idx.iter().map(|&j| surface[j as usize]));
            if normal.dot(reference) < 0.0 {
                -normal
            } else {
                normal
            }
        })
        .collect())
}

/// The unit normal of the least-squares plane through points (the covariance's
/// eigenvector of the smallest eigenvalue).
fn plane_normal(points: impl Iterator<Item = Vec3> + Clone) -> Vec3 {
    let n = points.clone().count().max(1) as f64;
    let mean = points
        .clone()
        .fold([0f64; 3], |s, p| {
            [s[0] + p.x as f64, s[1] + p.y as f64, s[2] + p.z as f64]
        })
        .map(|v| v / n);
    let mut cov = Matrix3::<f64>::zeros();
    for p in points {
        let d = nalgebra::Vector3::new(
            p.x as f64 - mean[0],
            p.y as f64 - mean[1],
            p.z as f64 - mean[2],
        );
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let (i, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold(
            (0, f64::INFINITY),
            |b, (i, &e)| if e < b.1 { (i, e) } else { b },
        );
    let v = eig.eigenvectors.column(i);
    Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32).normalize()
}
