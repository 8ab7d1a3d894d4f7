//! Earth mover's distance, the paper's definition: for equally sized clouds A and B,
//! `EMD(A, B) = min over bijections phi of mean_a |a - phi(a)|` (unsquared L2).
//!
//! [`EmdMode::Exact`] (the default) solves the assignment problem exactly: an
//! epsilon-scaling forward auction (Bertsekas) finds near-optimal prices quickly, then
//! shortest augmenting paths (Jonker-Volgenant) started from those prices repair every
//! row that is not tight, which makes the result optimal. [`EmdMode::Approximate`]
//! stops the auction once its duality gap is small enough and reports that gap.
//!
//! Costs are held in f32 (the precision of the input points); duals and sums in f64.

use glam::Vec3;

use crate::cloud::Batch;
use crate::error::{Error, Result, check_cloud};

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
    check_cloud("cloud A", a)?;
    check_cloud("cloud B", b)?;
    if a.len() != b.len() {
        return Err(Error::invalid(
            "clouds",
            format!("EMD needs equally many points, got {} and {}", a.len(), b.len()),
        ));
    }
    if let EmdMode::Approximate { max_relative_gap } = options.mode
        && !(max_relative_gap > 0.0 && max_relative_gap.is_finite())
    {
        return Err(Error::invalid("max_relative_gap", format!("must be positive and finite, got {max_relative_gap}")));
    }
    let cost = CostMatrix::new(a, b);
    let mut solver = Assignment::new(&cost);
    let dual = match options.mode {
        EmdMode::Exact => {
            solver.auction(None);
            solver.repair()
        }
        EmdMode::Approximate { max_relative_gap } => {
            solver.auction(Some(max_relative_gap));
            solver.dual_bound()
        }
    };
    let n = a.len() as f64;
    let distance = solver.row_to_col.iter().enumerate().map(|(i, &j)| f64::from(a[i].distance(b[j as usize]))).sum::<f64>() / n;
    let lower_bound = dual / n;
    Ok(Emd { distance, assignment: solver.row_to_col, lower_bound, gap: distance - lower_bound })
}

/// EMDs between matching clouds of two batches (`B x N` each), in parallel over the batch.
pub fn emd_batch(a: Batch<'_>, b: Batch<'_>, options: EmdOptions) -> Result<Vec<Emd>> {
    if a.len() != b.len() {
        return Err(Error::invalid("batch", format!("{} clouds in A but {} in B", a.len(), b.len())));
    }
    let results = crate::parallel::map_indices(a.len(), |i| {
        emd(a.cloud(i), b.cloud(i), options).map_err(|e| Error::invalid(format!("batch element {i}"), e.to_string()))
    });
    results.into_iter().collect()
}

/// Epsilon, relative to the largest cost, at which the exact solver hands over from the
/// auction to the augmenting-path repair: large enough for few price wars, small enough
/// for short paths.
const EXACT_HANDOVER_EPS: f32 = 1e-4;
/// The smallest epsilon, relative to the largest cost, that f32 prices resolve well.
const EPS_FLOOR: f32 = 1e-6;
/// Each auction phase divides epsilon by this.
const EPSILON_FACTOR: f32 = 6.0;
/// Auction lanes (one AVX register of f32).
const LANES: usize = 8;

/// Dense `n x n` costs `|a_i - b_j|` in f32, rows padded to a multiple of [`LANES`]
/// with +infinity.
struct CostMatrix {
    n: usize,
    stride: usize,
    data: Vec<f32>,
    max: f32,
}

impl CostMatrix {
    fn new(a: &[Vec3], b: &[Vec3]) -> CostMatrix {
        let n = a.len();
        let stride = n.div_ceil(LANES) * LANES;
        let mut data = vec![f32::INFINITY; n * stride];
        crate::parallel::fill_rows(&mut data, stride, |i, row| {
            for (c, &q) in row.iter_mut().zip(b) {
                *c = crate::neighbors::sq_dist(a[i], q).sqrt();
            }
        });
        let max = data.iter().copied().filter(|c| c.is_finite()).fold(0.0f32, f32::max);
        CostMatrix { n, stride, data, max }
    }

    fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.stride..(i + 1) * self.stride]
    }
}

/// The assignment state shared by the auction and the repair. The dual variables are
/// the column prices `price[j]` (the negated column duals): row `i`'s dual is then
/// `min_j (c_ij + price_j)` and reduced costs `c_ij + price_j - u_i` are non-negative.
struct Assignment<'c> {
    cost: &'c CostMatrix,
    price: Vec<f32>,
    row_to_col: Vec<u32>,
    col_to_row: Vec<u32>,
}

const NONE: u32 = u32::MAX;

impl<'c> Assignment<'c> {
    fn new(cost: &'c CostMatrix) -> Self {
        let n = cost.n;
        Assignment { cost, price: vec![0.0; cost.stride], row_to_col: vec![NONE; n], col_to_row: vec![NONE; n] }
    }

    /// Sum over rows of `min_j (c_ij + price_j)` minus the sum of prices: the dual
    /// objective, a lower bound on every assignment's total cost.
    fn dual_bound(&self) -> f64 {
        let n = self.cost.n;
        let rows: f64 = (0..n)
            .map(|i| {
                self.cost.row(i)[..n]
                    .iter()
                    .zip(&self.price)
                    .map(|(&c, &p)| f64::from(c) + f64::from(p))
                    .fold(f64::INFINITY, f64::min)
            })
            .sum();
        rows - self.price[..n].iter().map(|&p| f64::from(p)).sum::<f64>()
    }

    fn primal(&self) -> f64 {
        self.row_to_col.iter().enumerate().map(|(i, &j)| f64::from(self.cost.row(i)[j as usize])).sum()
    }

    /// Epsilon-scaling forward auction. With a target, until the assignment's relative
    /// duality gap is at most `target_gap` (or epsilon reaches its floor); without one,
    /// down to the exact solver's hand-over epsilon, with no gap checks.
    fn auction(&mut self, target_gap: Option<f64>) {
        let scale = self.cost.max.max(f32::MIN_POSITIVE);
        let last = scale * if target_gap.is_some() { EPS_FLOOR } else { EXACT_HANDOVER_EPS };
        let mut eps = scale / 4.0;
        loop {
            self.auction_phase(eps);
            if eps <= last || self.cost.n == 1 {
                return;
            }
            if let Some(target) = target_gap {
                let primal = self.primal();
                if primal - self.dual_bound() <= target * primal {
                    return;
                }
            }
            eps = (eps / EPSILON_FACTOR).max(last);
        }
    }

    /// One Gauss-Seidel auction phase at `eps`: every row starts unassigned and bids for
    /// its best column, raising that column's price by the bid increment plus `eps`.
    /// Ends with a complete assignment in which each row is within `eps` of its best.
    fn auction_phase(&mut self, eps: f32) {
        let n = self.cost.n;
        self.row_to_col.fill(NONE);
        self.col_to_row.fill(NONE);
        let mut unassigned: Vec<u32> = (0..n as u32).rev().collect();
        while let Some(i) = unassigned.pop() {
            let (j, best, second) = best_two(self.cost.row(i as usize), &self.price);
            // With one column (or all others infinitely expensive) bid just eps.
            let increment = if second.is_finite() { second - best } else { 0.0 };
            self.price[j] += increment + eps;
            let previous = self.col_to_row[j];
            if previous != NONE {
                self.row_to_col[previous as usize] = NONE;
                unassigned.push(previous);
            }
            self.col_to_row[j] = i;
            self.row_to_col[i as usize] = j as u32;
        }
    }

    /// Makes the assignment optimal: rows whose column is not their exact best under the
    /// current prices are freed, then reassigned one by one along shortest augmenting
    /// paths (Jonker-Volgenant with Dijkstra over reduced costs), which keeps the duals
    /// feasible and every assigned edge tight, the optimality conditions. Returns the
    /// dual objective `sum u + sum v`, which then equals the total cost.
    fn repair(&mut self) -> f64 {
        let n = self.cost.n;
        let mut v: Vec<f64> = self.price[..n].iter().map(|&p| -f64::from(p)).collect();
        let mut u = vec![0.0f64; n];
        for i in 0..n {
            let row = &self.cost.row(i)[..n];
            let best = row.iter().zip(&v).map(|(&c, &vj)| f64::from(c) - vj).fold(f64::INFINITY, f64::min);
            u[i] = best;
            let j = self.row_to_col[i] as usize;
            if f64::from(row[j]) - v[j] > best {
                self.col_to_row[j] = NONE;
                self.row_to_col[i] = NONE;
            }
        }
        let mut path = Paths::new(n);
        for i in 0..n {
            if self.row_to_col[i] == NONE {
                path.augment(self.cost, i, &mut u, &mut v, &mut self.row_to_col, &mut self.col_to_row);
            }
        }
        u.iter().sum::<f64>() + v.iter().sum::<f64>()
    }
}

/// The column with the lowest `c_j + p_j` (lowest index among ties), that value, and the
/// second-lowest value over the other columns.
#[inline]
fn best_two(row: &[f32], price: &[f32]) -> (usize, f32, f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { best_two_avx2(row, price) };
    }
    best_two_lanes(row, price)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn best_two_avx2(row: &[f32], price: &[f32]) -> (usize, f32, f32) {
    best_two_lanes(row, price)
}

#[inline(always)]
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
            arg[l] = if better { (c * LANES + l) as u32 } else { arg[l] };
            m1[l] = if better { v } else { m1[l] };
        }
    }
    let mut best = 0;
    for l in 1..LANES {
        if m1[l] < m1[best] || (m1[l] == m1[best] && arg[l] < arg[best]) {
            best = l;
        }
    }
    let mut second = m2[best];
    for l in 0..LANES {
        if l != best {
            second = second.min(m1[l]);
        }
    }
    (arg[best] as usize, m1[best], second)
}

/// Work arrays of the shortest augmenting path search, reused across rows.
struct Paths {
    shortest: Vec<f64>,
    pred: Vec<u32>,
    scanned_rows: Vec<u32>,
    scanned_cols: Vec<u32>,
    remaining: Vec<u32>,
}

impl Paths {
    fn new(n: usize) -> Paths {
        Paths {
            shortest: vec![f64::INFINITY; n],
            pred: vec![NONE; n],
            scanned_rows: Vec::with_capacity(n),
            scanned_cols: Vec::with_capacity(n),
            remaining: Vec::with_capacity(n),
        }
    }

    /// Assigns free row `start` along a shortest augmenting path and updates the duals
    /// (`u` rows, `v` columns, reduced cost `c_ij - u_i - v_j >= 0`).
    fn augment(&mut self, cost: &CostMatrix, start: usize, u: &mut [f64], v: &mut [f64], row_to_col: &mut [u32], col_to_row: &mut [u32]) {
        let n = cost.n;
        self.shortest.fill(f64::INFINITY);
        self.pred.fill(NONE);
        self.scanned_rows.clear();
        self.scanned_cols.clear();
        self.remaining.clear();
        self.remaining.extend(0..n as u32);
        let mut i = start;
        let mut min_val = 0.0f64;
        let sink = loop {
            self.scanned_rows.push(i as u32);
            let row = cost.row(i);
            let base = min_val - u[i];
            let mut lowest = f64::INFINITY;
            let mut pick = 0usize;
            for (k, &j) in self.remaining.iter().enumerate() {
                let j = j as usize;
                let r = base + f64::from(row[j]) - v[j];
                if r < self.shortest[j] {
                    self.shortest[j] = r;
                    self.pred[j] = i as u32;
                }
                let s = self.shortest[j];
                if s < lowest || (s == lowest && col_to_row[j] == NONE) {
                    lowest = s;
                    pick = k;
                }
            }
            min_val = lowest;
            let j = self.remaining.swap_remove(pick) as usize;
            if col_to_row[j] == NONE {
                break j;
            }
            self.scanned_cols.push(j as u32);
            i = col_to_row[j] as usize;
        };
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
