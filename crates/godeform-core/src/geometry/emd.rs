//! Earth mover's distance, the paper's definition: for equally sized clouds A and B,
//! `EMD(A, B) = min over bijections phi of mean_a |a - phi(a)|` (unsquared L2).
//!
//! [`EmdMode::Exact`] (the default) solves the assignment problem exactly: an
//! epsilon-scaling forward auction (Bertsekas) finds near-optimal prices quickly, then
//! shortest augmenting paths (Jonker-Volgenant) started from those prices repair every
//! row that is not tight, which makes the result optimal. [`EmdMode::Approximate`]
//! stops the auction once its duality gap is small enough and reports that gap.
//!
//! Costs are f32 (the precision of the input points); duals and sums f64. The costs
//! are held as a dense matrix while it fits the memory budget (`max_cost_bytes`);
//! beyond it the approximate mode computes each row when it reads it (the same values,
//! so the same result, in O(N) memory), and the exact mode is refused.

use glam::Vec3;

use crate::error::{Error, Result, check_cloud};
use crate::geometry::cloud::Batch;
use crate::simd::Simd;

/// How hard to solve the assignment.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum EmdMode {
    /// The optimal bijection.
    #[default]
    Exact,
    /// A bijection whose cost is certified within `max_relative_gap` of the optimum:
    /// `(distance - lower_bound) / distance <= max_relative_gap`.
    Approximate {
        /// Largest accepted relative duality gap, e.g. `1e-3`.
        max_relative_gap: f64,
    },
}

/// Options of [`emd`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EmdOptions {
    /// Exact or approximate.
    pub mode: EmdMode,
    /// Bytes the dense cost matrix may take; `None`: `GODEFORM_EMD_MAX_BYTES`, else
    /// [`DEFAULT_MAX_COST_BYTES`]. Beyond it the approximate mode computes costs on the
    /// fly and the exact mode is refused.
    pub max_cost_bytes: Option<u64>,
}

/// The earth mover's distance and the bijection behind it.
#[derive(Clone, Debug, PartialEq)]
pub struct Emd {
    /// `mean_i |a_i - b_{assignment[i]}|`, computed in f64.
    pub distance: f64,
    /// Point `i` of A goes to point `assignment[i]` of B; a permutation.
    pub assignment: Vec<u32>,
    /// A lower bound on the optimal mean cost from the dual solution.
    pub lower_bound: f64,
    /// `distance - lower_bound`: how far from optimal the result can be (zero up to
    /// rounding for [`EmdMode::Exact`]).
    pub gap: f64,
}

/// The EMD between `a` and `b`, which must be non-empty, finite and of equal size.
pub fn emd(a: &[Vec3], b: &[Vec3], options: EmdOptions) -> Result<Emd> {
    let dense = check_clouds(a, b, options)?;
    let cost = CostMatrix::new(a, b, None, dense)?;
    solve(&cost, options, |i, j| f64::from(a[i].distance(b[j])))
}

/// Part labels of both clouds and the cost of matching points of different labels.
#[derive(Clone, Copy, Debug)]
pub struct LabelPenalty<'l> {
    /// A label per point of A.
    pub a: &'l [u32],
    /// A label per point of B (the same label space as `a`).
    pub b: &'l [u32],
    /// Added to `|a_i - b_j|` when `a[i] != b[j]`; canonical units, finite, at least 0.
    pub mismatch: f32,
}

/// The optimal bijection under the part-aware cost `|a_i - b_j| + mismatch [label
/// differs]`: a correspondence that keeps parts on parts where the shapes allow it
/// (`mismatch = 0` is [`emd`]). `distance`, `lower_bound` and `gap` are of that cost's
/// mean; the plain transport of the bijection is `mean_i |a_i - b_{assignment[i]}|`.
pub fn emd_with_labels(
    a: &[Vec3],
    b: &[Vec3],
    labels: LabelPenalty<'_>,
    options: EmdOptions,
) -> Result<Emd> {
    let dense = check_clouds(a, b, options)?;
    for (name, l, p) in [("labels of A", labels.a, a), ("labels of B", labels.b, b)] {
        if l.len() != p.len() {
            return Err(Error::invalid(
                name,
                format!("{} labels for {} points", l.len(), p.len()),
            ));
        }
    }
    if !(labels.mismatch >= 0.0 && labels.mismatch.is_finite()) {
        return Err(Error::invalid(
            "mismatch cost",
            format!("must be finite and at least 0, got {}", labels.mismatch),
        ));
    }
    let cost = CostMatrix::new(a, b, Some(labels), dense)?;
    let (la, lb, m) = (labels.a, labels.b, f64::from(labels.mismatch));
    solve(&cost, options, |i, j| {
        f64::from(a[i].distance(b[j])) + if la[i] == lb[j] { 0.0 } else { m }
    })
}

/// The memory the EMD solvers may take for their dense cost matrix (4 GiB, about 32 000
/// points), unless [`EmdOptions::max_cost_bytes`] or the environment variable
/// `GODEFORM_EMD_MAX_BYTES` says otherwise.
pub const DEFAULT_MAX_COST_BYTES: u64 = 4 << 30;

/// The bytes of the cost matrix of `n`-point clouds.
pub fn cost_bytes(n: usize) -> u64 {
    (n as u64).saturating_mul(n.div_ceil(PAD) as u64 * PAD as u64) * 4
}

fn max_cost_bytes(options: EmdOptions) -> u64 {
    options.max_cost_bytes.unwrap_or_else(|| {
        std::env::var("GODEFORM_EMD_MAX_BYTES")
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
            .filter(|&v| v > 0)
            .unwrap_or(DEFAULT_MAX_COST_BYTES)
    })
}

/// Refuses empty, non-finite or unequal clouds, an exact EMD whose cost matrix would
/// exceed the memory budget, and a bad approximate gap. Returns whether the dense
/// matrix fits the budget.
fn check_clouds(a: &[Vec3], b: &[Vec3], options: EmdOptions) -> Result<bool> {
    check_cloud("cloud A", a)?;
    check_cloud("cloud B", b)?;
    let (need, limit) = (cost_bytes(a.len()), max_cost_bytes(options));
    let dense = need <= limit;
    if a.len() == b.len() && !dense && options.mode == EmdMode::Exact {
        return Err(Error::invalid(
            "clouds",
            format!(
                "an exact EMD of {} points needs a {:.1} GB cost matrix, more than the budget of \
                 {:.1} GB (GODEFORM_EMD_MAX_BYTES); use the approximate EMD, which computes \
                 costs on the fly (godeform metrics --emd-max-gap 1e-3, godeform.emd(..., \
                 max_relative_gap=1e-3)), subsample both clouds (farthest point sampling to \
                 16384 points costs 1.1 GB) or compute Chamfer alone (godeform metrics --chamfer-only)",
                a.len(),
                need as f64 / 1e9,
                limit as f64 / 1e9
            ),
        ));
    }
    if a.len() != b.len() {
        return Err(Error::invalid(
            "clouds",
            format!(
                "EMD needs equally many points, got {} and {}",
                a.len(),
                b.len()
            ),
        ));
    }
    if let EmdMode::Approximate { max_relative_gap } = options.mode
        && !(max_relative_gap > 0.0 && max_relative_gap.is_finite())
    {
        return Err(Error::invalid(
            "max_relative_gap",
            format!("must be positive and finite, got {max_relative_gap}"),
        ));
    }
    Ok(dense)
}

/// Solves the assignment of `cost`; `pair_cost(i, j)` is the pair's cost in f64, whose
/// mean over the bijection is the reported distance. Stops with [`Error::Cancelled`]
/// when asked to (`crate::cancel`).
fn solve(
    cost: &CostMatrix<'_>,
    options: EmdOptions,
    pair_cost: impl Fn(usize, usize) -> f64,
) -> Result<Emd> {
    let mut solver = Assignment::new(cost);
    let dual = match options.mode {
        EmdMode::Exact => {
            solver.auction(None)?;
            solver.repair()?
        }
        EmdMode::Approximate { max_relative_gap } => {
            solver.auction(Some(max_relative_gap))?;
            solver.dual_bound()
        }
    };
    let n = cost.n as f64;
    let distance = solver
        .row_to_col
        .iter()
        .enumerate()
        .map(|(i, &j)| pair_cost(i, j as usize))
        .sum::<f64>()
        / n;
    let lower_bound = dual / n;
    Ok(Emd {
        distance,
        assignment: solver.row_to_col,
        lower_bound,
        gap: distance - lower_bound,
    })
}

/// EMDs between matching clouds of two batches (`B x N` each), in parallel over the batch,
/// with as many pairs at once as the memory budget holds dense cost matrices.
pub fn emd_batch(a: Batch<'_>, b: Batch<'_>, options: EmdOptions) -> Result<Vec<Emd>> {
    // The memory budget holds for the whole call: as many pairs at once as their dense
    // cost matrices fit in it (one at least; one over it is refused or solved on the fly).
    let need = cost_bytes(a.points_per_cloud()).max(1);
    let at_once = usize::try_from(max_cost_bytes(options) / need).unwrap_or(usize::MAX);
    a.zip_map_at_most(&b, at_once, |x, y| emd(x, y, options))
}

/// Epsilon, relative to the largest cost, at which the exact solver hands over from the
/// auction to the augmenting-path repair: large enough for few price wars, small enough
/// for short paths.
const EXACT_HANDOVER_EPS: f32 = 1e-4;
/// The smallest epsilon, relative to the largest cost, that f32 prices resolve well.
const EPS_FLOOR: f32 = 1e-6;
/// Epsilon of the first auction phase, relative to the cost scale.
const FIRST_EPS: f32 = 0.05;
/// Each auction phase divides epsilon by this.
const EPSILON_FACTOR: f32 = 4.0;
/// The smallest cost scale: a cloud of coincident points would otherwise give a
/// subnormal epsilon, and subnormal prices make every bid a hundred times slower.
const MIN_SCALE: f32 = 1e-20;
/// Bids (and repaired rows) between checks for a cancellation request.
const CANCEL_CHECK_EVERY: u32 = 256;
/// Auction lanes of the portable and AVX2 code (one AVX register of f32).
const LANES: usize = 8;
/// Rows are padded to a multiple of this: every kernel's lane count (16 f32 for AVX-512).
const PAD: usize = 16;

/// The `n x n` costs `|a_i - b_j|` (plus a label penalty) in f32, rows padded to a
/// multiple of [`PAD`] with +infinity: held densely, or computed row by row on demand
/// (the same values) when the dense matrix exceeds the memory budget.
struct CostMatrix<'p> {
    n: usize,
    stride: usize,
    a: &'p [Vec3],
    /// B as structure of arrays.
    b: [Vec<f32>; 3],
    labels: Option<LabelPenalty<'p>>,
    /// The dense rows, or empty when rows are computed on demand.
    dense: Vec<f32>,
    /// An upper bound on every cost (the diagonal of the joint bounding box), which sets
    /// the scale of the auction's epsilon.
    scale: f32,
}

impl<'p> CostMatrix<'p> {
    fn new(
        a: &'p [Vec3],
        b: &[Vec3],
        labels: Option<LabelPenalty<'p>>,
        dense: bool,
    ) -> Result<CostMatrix<'p>> {
        let n = a.len();
        let (lo, hi) = a
            .iter()
            .chain(b)
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &p| {
                (lo.min(p), hi.max(p))
            });
        let mut cost = CostMatrix {
            n,
            stride: n.div_ceil(PAD) * PAD,
            a,
            b: [
                b.iter().map(|p| p.x).collect(),
                b.iter().map(|p| p.y).collect(),
                b.iter().map(|p| p.z).collect(),
            ],
            labels,
            dense: Vec::new(),
            scale: ((hi - lo).length() + labels.map_or(0.0, |l| l.mismatch)).max(MIN_SCALE),
        };
        if dense {
            let mut data = vec![f32::INFINITY; n * cost.stride];
            crate::parallel::fill_rows(&mut data, cost.stride, |i, row| cost.fill_row(i, row))?;
            cost.dense = data;
        }
        Ok(cost)
    }

    /// Writes the costs of row `i` into the first `n` entries of `row`.
    fn fill_row(&self, i: usize, row: &mut [f32]) {
        let p = self.a[i];
        let [bx, by, bz] = &self.b;
        for (((c, &x), &y), &z) in row.iter_mut().zip(bx).zip(by).zip(bz) {
            *c = distance(p, x, y, z);
        }
        if let Some(l) = self.labels {
            let la = l.a[i];
            for (c, &lb) in row.iter_mut().zip(l.b) {
                if lb != la {
                    *c += l.mismatch;
                }
            }
        }
    }

    /// A buffer for [`CostMatrix::row`]: empty when the matrix is dense.
    fn scratch(&self) -> Vec<f32> {
        if self.dense.is_empty() {
            vec![f32::INFINITY; self.stride]
        } else {
            Vec::new()
        }
    }

    /// Row `i` (padded length), from the dense matrix or computed into `scratch` (from
    /// [`CostMatrix::scratch`]).
    fn row<'s>(&'s self, i: usize, scratch: &'s mut [f32]) -> &'s [f32] {
        if self.dense.is_empty() {
            self.fill_row(i, scratch);
            scratch
        } else {
            &self.dense[i * self.stride..(i + 1) * self.stride]
        }
    }

    /// The cost of the pair `(i, j)`.
    fn at(&self, i: usize, j: usize) -> f32 {
        if !self.dense.is_empty() {
            return self.dense[i * self.stride + j];
        }
        let d = distance(self.a[i], self.b[0][j], self.b[1][j], self.b[2][j]);
        match self.labels {
            Some(l) if l.a[i] != l.b[j] => d + l.mismatch,
            _ => d,
        }
    }
}

/// `|p - (x, y, z)|` in f32: the formula of `neighbors::sq_dist`, on structure-of-arrays
/// data, so that the dense and on-demand rows hold the same values.
#[inline]
fn distance(p: Vec3, x: f32, y: f32, z: f32) -> f32 {
    let (dx, dy, dz) = (p.x - x, p.y - y, p.z - z);
    (dx * dx + dy * dy + dz * dz).sqrt()
}

/// The assignment state shared by the auction and the repair. The dual variables are
/// the column prices `price[j]` (the negated column duals): row `i`'s dual is then
/// `min_j (c_ij + price_j)` and reduced costs `c_ij + price_j - u_i` are non-negative.
struct Assignment<'c> {
    cost: &'c CostMatrix<'c>,
    price: Vec<f32>,
    row_to_col: Vec<u32>,
    col_to_row: Vec<u32>,
}

const NONE: u32 = u32::MAX;

impl<'c> Assignment<'c> {
    fn new(cost: &'c CostMatrix<'c>) -> Self {
        let n = cost.n;
        Assignment {
            cost,
            price: vec![0.0; cost.stride],
            row_to_col: vec![NONE; n],
            col_to_row: vec![NONE; n],
        }
    }

    /// Sum over rows of `min_j (c_ij + price_j)` minus the sum of prices: the dual
    /// objective, a lower bound on every assignment's total cost.
    fn dual_bound(&self) -> f64 {
        let n = self.cost.n;
        let mut scratch = self.cost.scratch();
        let rows: f64 = (0..n)
            .map(|i| {
                self.cost.row(i, &mut scratch)[..n]
                    .iter()
                    .zip(&self.price)
                    .map(|(&c, &p)| f64::from(c) + f64::from(p))
                    .fold(f64::INFINITY, f64::min)
            })
            .sum();
        rows - self.price[..n].iter().map(|&p| f64::from(p)).sum::<f64>()
    }

    fn primal(&self) -> f64 {
        self.row_to_col
            .iter()
            .enumerate()
            .map(|(i, &j)| f64::from(self.cost.at(i, j as usize)))
            .sum()
    }

    /// Epsilon-scaling forward auction. With a target, until the assignment's relative
    /// duality gap is at most `target_gap` (or epsilon reaches its floor); without one,
    /// down to the exact solver's hand-over epsilon, with no gap checks.
    fn auction(&mut self, target_gap: Option<f64>) -> Result<()> {
        let scale = self.cost.scale;
        let last = scale
            * if target_gap.is_some() {
                EPS_FLOOR
            } else {
                EXACT_HANDOVER_EPS
            };
        let mut eps = scale * FIRST_EPS;
        loop {
            self.auction_phase(eps)?;
            if eps <= last || self.cost.n == 1 {
                return Ok(());
            }
            if let Some(target) = target_gap {
                let primal = self.primal();
                if primal - self.dual_bound() <= target * primal {
                    return Ok(());
                }
            }
            eps = (eps / EPSILON_FACTOR).max(last);
        }
    }

    /// One Gauss-Seidel auction phase at `eps`: every row starts unassigned and bids for
    /// its best column, raising that column's price by the bid increment plus `eps`.
    /// Ends with a complete assignment in which each row is within `eps` of its best.
    fn auction_phase(&mut self, eps: f32) -> Result<()> {
        let n = self.cost.n;
        self.row_to_col.fill(NONE);
        self.col_to_row.fill(NONE);
        let mut unassigned: Vec<u32> = (0..n as u32).rev().collect();
        let mut scratch = self.cost.scratch();
        let mut bids = 0u32;
        while let Some(i) = unassigned.pop() {
            bids = bids.wrapping_add(1);
            if bids.is_multiple_of(CANCEL_CHECK_EVERY) {
                crate::cancel::check()?;
            }
            let row = self.cost.row(i as usize, &mut scratch);
            let (j, best, second) = best_two(row, &self.price);
            // With one column (or all others infinitely expensive) bid just eps.
            let increment = if second.is_finite() {
                second - best
            } else {
                0.0
            };
            self.price[j] += increment + eps;
            let previous = self.col_to_row[j];
            if previous != NONE {
                self.row_to_col[previous as usize] = NONE;
                unassigned.push(previous);
            }
            self.col_to_row[j] = i;
            self.row_to_col[i as usize] = j as u32;
        }
        Ok(())
    }

    /// Makes the assignment optimal: rows whose column is not their exact best under the
    /// current prices are freed, then reassigned one by one along shortest augmenting
    /// paths (Jonker-Volgenant with Dijkstra over reduced costs), which keeps the duals
    /// feasible and every assigned edge tight, the optimality conditions. Returns the
    /// dual objective `sum u + sum v`, which then equals the total cost. Needs the dense
    /// matrix (the exact mode is refused without it).
    fn repair(&mut self) -> Result<f64> {
        let n = self.cost.n;
        let mut scratch = self.cost.scratch();
        let mut v: Vec<f64> = self
            .price
            .iter()
            .enumerate()
            .map(|(j, &p)| if j < n { -f64::from(p) } else { 0.0 })
            .collect();
        let mut u = vec![0.0f64; n];
        for i in 0..n {
            let row = &self.cost.row(i, &mut scratch)[..n];
            let best = row
                .iter()
                .zip(&v)
                .map(|(&c, &vj)| f64::from(c) - vj)
                .fold(f64::INFINITY, f64::min);
            u[i] = best;
            let j = self.row_to_col[i] as usize;
            if f64::from(row[j]) - v[j] > best {
                self.col_to_row[j] = NONE;
                self.row_to_col[i] = NONE;
            }
        }
        let mut path = Paths::new(self.cost, &self.col_to_row);
        for i in 0..n {
            if i.is_multiple_of(CANCEL_CHECK_EVERY as usize) {
                crate::cancel::check()?;
            }
            if self.row_to_col[i] == NONE {
                path.augment(
                    self.cost,
                    i,
                    &mut u,
                    &mut v,
                    &mut self.row_to_col,
                    &mut self.col_to_row,
                );
            }
        }
        Ok(u.iter().sum::<f64>() + v[..n].iter().sum::<f64>())
    }
}

/// The column with the lowest `c_j + p_j` (lowest index among ties), that value, and the
/// second-lowest value over the other columns. `row` and `price` have the padded length.
#[inline]
fn best_two(row: &[f32], price: &[f32]) -> (usize, f32, f32) {
    match crate::simd::simd() {
        // SAFETY: `simd()` reports only levels the CPU supports.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx512 => unsafe { simd::best_two_avx512(row, price) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx2 => unsafe { simd::best_two_avx2(row, price) },
        _ => best_two_lanes(row, price),
    }
}

/// Per-lane running minimum, its index and the lane's second minimum, then the
/// reduction over lanes; [`simd::best_two_avx2`] computes exactly the same.
fn best_two_lanes(row: &[f32], price: &[f32]) -> (usize, f32, f32) {
    let mut m1 = [f32::INFINITY; LANES];
    let mut m2 = [f32::INFINITY; LANES];
    let mut arg = [0u32; LANES];
    let (rows, _) = row.as_chunks::<LANES>();
    let (prices, _) = price.as_chunks::<LANES>();
    for (c, (r, p)) in rows.iter().zip(prices).enumerate() {
        for l in 0..LANES {
            let v = r[l] + p[l];
            let better = v < m1[l];
            m2[l] = m2[l].min(if better { m1[l] } else { v });
            arg[l] = if better {
                (c * LANES + l) as u32
            } else {
                arg[l]
            };
            m1[l] = if better { v } else { m1[l] };
        }
    }
    reduce_best_two(&m1, &m2, &arg)
}

fn reduce_best_two<const W: usize>(
    m1: &[f32; W],
    m2: &[f32; W],
    arg: &[u32; W],
) -> (usize, f32, f32) {
    let mut best = 0;
    for l in 1..W {
        if m1[l] < m1[best] || (m1[l] == m1[best] && arg[l] < arg[best]) {
            best = l;
        }
    }
    let mut second = m2[best];
    for l in 0..W {
        if l != best {
            second = second.min(m1[l]);
        }
    }
    (arg[best] as usize, m1[best], second)
}

/// Dijkstra lanes over f64 (four to an AVX register).
const PATH_LANES: usize = 4;

/// One relaxation step of the shortest augmenting path search from row `i`, over every
/// column `j` (arrays of the padded length): with `r = ((base + c_j) - v_j) + penalty_j`,
/// `shortest_j` drops to `r` (recording `pred_j = i`) where that is lower; then returns
/// the column of lowest `shortest_j + penalty_j` (columns already settled carry an
/// infinite penalty), preferring a free column among equals, and that value.
#[allow(clippy::too_many_arguments)]
#[inline]
fn relax(
    row: &[f32],
    v: &[f64],
    penalty: &[f64],
    free: &[f64],
    shortest: &mut [f64],
    pred: &mut [f64],
    base: f64,
    i: f64,
) -> (usize, f64) {
    match crate::simd::simd() {
        // SAFETY: `simd()` reports only levels the CPU supports.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx512 => unsafe {
            simd::relax_avx512(row, v, penalty, free, shortest, pred, base, i)
        },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx2 => unsafe { simd::relax_avx2(row, v, penalty, free, shortest, pred, base, i) },
        _ => relax_lanes(row, v, penalty, free, shortest, pred, base, i),
    }
}

/// [`relax`] in plain Rust, lane by lane exactly as [`simd::relax_avx2`] does it.
#[allow(clippy::too_many_arguments)]
fn relax_lanes(
    row: &[f32],
    v: &[f64],
    penalty: &[f64],
    free: &[f64],
    shortest: &mut [f64],
    pred: &mut [f64],
    base: f64,
    i: f64,
) -> (usize, f64) {
    let mut m = [f64::INFINITY; PATH_LANES];
    let mut k = [-1.0f64; PATH_LANES];
    let mut bf = [0.0f64; PATH_LANES];
    for j0 in (0..v.len()).step_by(PATH_LANES) {
        for l in 0..PATH_LANES {
            let j = j0 + l;
            let r = ((base + f64::from(row[j])) - v[j]) + penalty[j];
            if r < shortest[j] {
                shortest[j] = r;
                pred[j] = i;
            }
            let sel = shortest[j] + penalty[j];
            if sel < m[l] || (sel == m[l] && free[j] == 1.0 && bf[l] != 1.0) {
                m[l] = sel;
                k[l] = j as f64;
                bf[l] = free[j];
            }
        }
    }
    reduce_pick(&m, &k, &bf)
}

/// Across lanes: the lowest value, then a free column, then the lowest index, so that
/// the pick does not depend on the lane count.
fn reduce_pick<const W: usize>(m: &[f64; W], k: &[f64; W], bf: &[f64; W]) -> (usize, f64) {
    let mut best = 0;
    for l in 1..W {
        let tie = m[l] == m[best];
        if m[l] < m[best]
            || (tie && bf[l] > bf[best])
            || (tie && bf[l] == bf[best] && k[l] < k[best])
        {
            best = l;
        }
    }
    (k[best] as usize, m[best])
}

#[cfg(target_arch = "x86_64")]
mod simd {
    use std::arch::x86_64::*;

    use super::{LANES, PATH_LANES, reduce_best_two, reduce_pick};

    /// [`super::best_two_lanes`] with AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn best_two_avx2(row: &[f32], price: &[f32]) -> (usize, f32, f32) {
        let len = row.len().min(price.len()) / LANES * LANES;
        let mut m1 = _mm256_set1_ps(f32::INFINITY);
        let mut m2 = m1;
        let mut arg = _mm256_setzero_si256();
        let mut idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let step = _mm256_set1_epi32(LANES as i32);
        for j0 in (0..len).step_by(LANES) {
            // SAFETY: j0 + LANES <= len <= both lengths.
            let v = unsafe {
                _mm256_add_ps(
                    _mm256_loadu_ps(row.as_ptr().add(j0)),
                    _mm256_loadu_ps(price.as_ptr().add(j0)),
                )
            };
            let better = _mm256_cmp_ps::<_CMP_LT_OQ>(v, m1);
            m2 = _mm256_min_ps(_mm256_blendv_ps(v, m1, better), m2);
            arg = _mm256_blendv_epi8(arg, idx, _mm256_castps_si256(better));
            m1 = _mm256_blendv_ps(m1, v, better);
            idx = _mm256_add_epi32(idx, step);
        }
        let (mut a1, mut a2, mut ai) = ([0f32; LANES], [0f32; LANES], [0u32; LANES]);
        // SAFETY: the arrays hold exactly one register each.
        unsafe {
            _mm256_storeu_ps(a1.as_mut_ptr(), m1);
            _mm256_storeu_ps(a2.as_mut_ptr(), m2);
            _mm256_storeu_si256(ai.as_mut_ptr().cast(), arg);
        }
        reduce_best_two(&a1, &a2, &ai)
    }

    /// [`super::best_two_lanes`] with AVX-512 (sixteen lanes, mask registers).
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn best_two_avx512(row: &[f32], price: &[f32]) -> (usize, f32, f32) {
        const W: usize = 16;
        let len = row.len().min(price.len()) / W * W;
        let mut m1 = _mm512_set1_ps(f32::INFINITY);
        let mut m2 = m1;
        let mut arg = _mm512_setzero_si512();
        let mut idx = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        let step = _mm512_set1_epi32(W as i32);
        for j0 in (0..len).step_by(W) {
            // SAFETY: j0 + W <= len <= both lengths.
            let v = unsafe {
                _mm512_add_ps(
                    _mm512_loadu_ps(row.as_ptr().add(j0)),
                    _mm512_loadu_ps(price.as_ptr().add(j0)),
                )
            };
            let better = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(v, m1);
            m2 = _mm512_min_ps(_mm512_mask_blend_ps(better, v, m1), m2);
            arg = _mm512_mask_mov_epi32(arg, better, idx);
            m1 = _mm512_mask_mov_ps(m1, better, v);
            idx = _mm512_add_epi32(idx, step);
        }
        let (mut a1, mut a2, mut ai) = ([0f32; W], [0f32; W], [0u32; W]);
        // SAFETY: the arrays hold exactly one register each.
        unsafe {
            _mm512_storeu_ps(a1.as_mut_ptr(), m1);
            _mm512_storeu_ps(a2.as_mut_ptr(), m2);
            _mm512_storeu_si512(ai.as_mut_ptr().cast(), arg);
        }
        reduce_best_two(&a1, &a2, &ai)
    }

    /// [`super::relax_lanes`] with AVX-512 (eight f64 lanes, mask registers).
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn relax_avx512(
        row: &[f32],
        v: &[f64],
        penalty: &[f64],
        free: &[f64],
        shortest: &mut [f64],
        pred: &mut [f64],
        base: f64,
        i: f64,
    ) -> (usize, f64) {
        const W: usize = 8;
        let len = v
            .len()
            .min(row.len())
            .min(penalty.len())
            .min(free.len())
            .min(shortest.len())
            .min(pred.len())
            / W
            * W;
        let basev = _mm512_set1_pd(base);
        let iv = _mm512_set1_pd(i);
        let one = _mm512_set1_pd(1.0);
        let mut m = _mm512_set1_pd(f64::INFINITY);
        let mut k = _mm512_set1_pd(-1.0);
        let mut bf = _mm512_setzero_pd();
        let mut jv = _mm512_setr_pd(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let step = _mm512_set1_pd(W as f64);
        for j0 in (0..len).step_by(W) {
            // SAFETY: j0 + W <= len <= every array's length.
            unsafe {
                let c = _mm512_cvtps_pd(_mm256_loadu_ps(row.as_ptr().add(j0)));
                let pen = _mm512_loadu_pd(penalty.as_ptr().add(j0));
                let r = _mm512_add_pd(
                    _mm512_sub_pd(_mm512_add_pd(basev, c), _mm512_loadu_pd(v.as_ptr().add(j0))),
                    pen,
                );
                let old = _mm512_loadu_pd(shortest.as_ptr().add(j0));
                let lower = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(r, old);
                let s = _mm512_mask_mov_pd(old, lower, r);
                _mm512_storeu_pd(shortest.as_mut_ptr().add(j0), s);
                let p = _mm512_mask_mov_pd(_mm512_loadu_pd(pred.as_ptr().add(j0)), lower, iv);
                _mm512_storeu_pd(pred.as_mut_ptr().add(j0), p);
                let sel = _mm512_add_pd(s, pen);
                let fr = _mm512_loadu_pd(free.as_ptr().add(j0));
                let is_free = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(fr, one);
                let best_free = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(bf, one);
                let tie = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(sel, m) & is_free & !best_free;
                let better = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(sel, m) | tie;
                m = _mm512_mask_mov_pd(m, better, sel);
                k = _mm512_mask_mov_pd(k, better, jv);
                bf = _mm512_mask_mov_pd(bf, better, fr);
            }
            jv = _mm512_add_pd(jv, step);
        }
        let (mut am, mut ak, mut abf) = ([0f64; W], [0f64; W], [0f64; W]);
        // SAFETY: the arrays hold exactly one register each.
        unsafe {
            _mm512_storeu_pd(am.as_mut_ptr(), m);
            _mm512_storeu_pd(ak.as_mut_ptr(), k);
            _mm512_storeu_pd(abf.as_mut_ptr(), bf);
        }
        reduce_pick(&am, &ak, &abf)
    }

    /// [`super::relax_lanes`] with AVX2.
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn relax_avx2(
        row: &[f32],
        v: &[f64],
        penalty: &[f64],
        free: &[f64],
        shortest: &mut [f64],
        pred: &mut [f64],
        base: f64,
        i: f64,
    ) -> (usize, f64) {
        let len = v
            .len()
            .min(row.len())
            .min(penalty.len())
            .min(free.len())
            .min(shortest.len())
            .min(pred.len())
            / PATH_LANES
            * PATH_LANES;
        let basev = _mm256_set1_pd(base);
        let iv = _mm256_set1_pd(i);
        let one = _mm256_set1_pd(1.0);
        let mut m = _mm256_set1_pd(f64::INFINITY);
        let mut k = _mm256_set1_pd(-1.0);
        let mut bf = _mm256_setzero_pd();
        let mut jv = _mm256_setr_pd(0.0, 1.0, 2.0, 3.0);
        let step = _mm256_set1_pd(PATH_LANES as f64);
        for j0 in (0..len).step_by(PATH_LANES) {
            // SAFETY: j0 + PATH_LANES <= len <= every array's length.
            unsafe {
                let c = _mm256_cvtps_pd(_mm_loadu_ps(row.as_ptr().add(j0)));
                let pen = _mm256_loadu_pd(penalty.as_ptr().add(j0));
                let r = _mm256_add_pd(
                    _mm256_sub_pd(_mm256_add_pd(basev, c), _mm256_loadu_pd(v.as_ptr().add(j0))),
                    pen,
                );
                let old = _mm256_loadu_pd(shortest.as_ptr().add(j0));
                let lower = _mm256_cmp_pd::<_CMP_LT_OQ>(r, old);
                let s = _mm256_blendv_pd(old, r, lower);
                _mm256_storeu_pd(shortest.as_mut_ptr().add(j0), s);
                let p = _mm256_blendv_pd(_mm256_loadu_pd(pred.as_ptr().add(j0)), iv, lower);
                _mm256_storeu_pd(pred.as_mut_ptr().add(j0), p);
                let sel = _mm256_add_pd(s, pen);
                let fr = _mm256_loadu_pd(free.as_ptr().add(j0));
                let is_free = _mm256_cmp_pd::<_CMP_EQ_OQ>(fr, one);
                let best_free = _mm256_cmp_pd::<_CMP_EQ_OQ>(bf, one);
                let tie = _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_EQ_OQ>(sel, m),
                    _mm256_andnot_pd(best_free, is_free),
                );
                let better = _mm256_or_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(sel, m), tie);
                m = _mm256_blendv_pd(m, sel, better);
                k = _mm256_blendv_pd(k, jv, better);
                bf = _mm256_blendv_pd(bf, fr, better);
            }
            jv = _mm256_add_pd(jv, step);
        }
        let (mut am, mut ak, mut abf) =
            ([0f64; PATH_LANES], [0f64; PATH_LANES], [0f64; PATH_LANES]);
        // SAFETY: the arrays hold exactly one register each.
        unsafe {
            _mm256_storeu_pd(am.as_mut_ptr(), m);
            _mm256_storeu_pd(ak.as_mut_ptr(), k);
            _mm256_storeu_pd(abf.as_mut_ptr(), bf);
        }
        reduce_pick(&am, &ak, &abf)
    }
}

/// Work arrays of the shortest augmenting path search, reused across rows, all of the
/// cost matrix's padded length (padding columns carry an infinite penalty).
struct Paths {
    shortest: Vec<f64>,
    pred: Vec<f64>,
    penalty: Vec<f64>,
    /// 1.0 for a column no row is assigned to, else 0.0.
    free: Vec<f64>,
    scanned_rows: Vec<u32>,
    scanned_cols: Vec<u32>,
}

impl Paths {
    fn new(cost: &CostMatrix<'_>, col_to_row: &[u32]) -> Paths {
        let mut free = vec![0.0; cost.stride];
        for (f, &r) in free.iter_mut().zip(col_to_row) {
            *f = if r == NONE { 1.0 } else { 0.0 };
        }
        Paths {
            shortest: vec![f64::INFINITY; cost.stride],
            pred: vec![0.0; cost.stride],
            penalty: vec![f64::INFINITY; cost.stride],
            free,
            scanned_rows: Vec::with_capacity(cost.n),
            scanned_cols: Vec::with_capacity(cost.n),
        }
    }

    /// Assigns free row `start` along a shortest augmenting path and updates the duals
    /// (`u` rows, `v` columns padded with zeros; reduced cost `c_ij - u_i - v_j >= 0`).
    fn augment(
        &mut self,
        cost: &CostMatrix<'_>,
        start: usize,
        u: &mut [f64],
        v: &mut [f64],
        row_to_col: &mut [u32],
        col_to_row: &mut [u32],
    ) {
        let n = cost.n;
        let mut scratch = cost.scratch();
        self.shortest.fill(f64::INFINITY);
        self.penalty[..n].fill(0.0);
        self.scanned_rows.clear();
        self.scanned_cols.clear();
        let mut i = start;
        let sink = loop {
            self.scanned_rows.push(i as u32);
            let base = match self.scanned_cols.last() {
                Some(&j) => self.shortest[j as usize] - u[i],
                None => -u[i],
            };
            let (j, _) = relax(
                cost.row(i, &mut scratch),
                v,
                &self.penalty,
                &self.free,
                &mut self.shortest,
                &mut self.pred,
                base,
                i as f64,
            );
            self.penalty[j] = f64::INFINITY;
            if col_to_row[j] == NONE {
                break j;
            }
            self.scanned_cols.push(j as u32);
            i = col_to_row[j] as usize;
        };
        let min_val = self.shortest[sink];
        u[start] += min_val;
        for &r in &self.scanned_rows[1..] {
            let r = r as usize;
            u[r] += min_val - self.shortest[row_to_col[r] as usize];
        }
        for &c in &self.scanned_cols {
            let c = c as usize;
            v[c] -= min_val - self.shortest[c];
        }
        let mut j = sink;
        self.free[sink] = 0.0;
        loop {
            let i = self.pred[j] as usize;
            col_to_row[j] = i as u32;
            let next = std::mem::replace(&mut row_to_col[i], j as u32);
            if i == start {
                break;
            }
            j = next as usize;
        }
    }
}
