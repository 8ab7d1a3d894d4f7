//! `fit`, the classical baseline: a non-learned deformation of a template onto a
//! target's partial point cloud (back-projected from depth, the information the paper
//! gives its optimisation baselines). It minimises, over the deformed points `X'`,
//!
//! `E(X') = (1 / |P|) sum_p min_j |p - x'_j|^2 + w_arap ARAP(X, X') + w_lap Lap(X, X')`
//!
//! (one-sided squared Chamfer from the partial cloud `P` to the deformed template, then
//! the [`crate::arap`] and [`crate::laplacian`] energies on the template's k-NN graph)
//! with L-BFGS and an Armijo backtracking line search. The nearest-neighbour term is
//! piecewise smooth; its gradient is taken with the assignment held fixed, which is the
//! gradient wherever the assignment does not change.

use glam::{DVec3, Vec3};

use crate::arap::arap_energy;
use crate::error::{Error, Result, check_cloud};
use crate::graph::Graph;
use crate::laplacian::laplacian_energy;
use crate::neighbors::knn;
use crate::sampling::farthest_point_sampling;

/// Settings of [`fit`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitOptions {
    /// Weight of the ARAP energy.
    pub arap_weight: f64,
    /// Weight of the Laplacian energy (change of the Laplacian coordinates).
    pub laplacian_weight: f64,
    /// Neighbours per point of the template graph.
    pub neighbors: usize,
    /// The partial cloud is reduced to at most this many points by farthest point
    /// sampling (it can hold one point per pixel).
    pub max_partial_points: usize,
    /// At most this many L-BFGS iterations.
    pub iterations: usize,
    /// Stop when an iteration lowers the energy by less than this share of it.
    pub tolerance: f64,
    /// Number of (step, gradient change) pairs L-BFGS keeps.
    pub history: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            // Chosen on a tuning set (seed 7, 101 test targets, random templates) over
            // ARAP 0.01..10 x Laplacian 0..30; the optimum is flat around these.
            arap_weight: 0.1,
            laplacian_weight: 3.0,
            neighbors: 8,
            max_partial_points: 2048,
            iterations: 200,
            tolerance: 1e-7,
            history: 10,
        }
    }
}

/// The outcome of [`fit`].
#[derive(Clone, Debug, PartialEq)]
pub struct Fit {
    /// The deformed template, in correspondence with the template's points.
    pub points: Vec<Vec3>,
    /// The objective at the starting points (before fitting).
    pub initial_energy: f64,
    /// The objective at `points`.
    pub energy: f64,
    /// Its one-sided Chamfer term (unweighted).
    pub chamfer: f64,
    /// L-BFGS iterations taken.
    pub iterations: usize,
}

/// The objective of [`fit`]: the template graph, the partial cloud and the weights.
pub struct FitObjective<'a> {
    template: &'a [Vec3],
    partial: Vec<Vec3>,
    graph: Graph,
    options: FitOptions,
}

/// An objective value, its one-sided Chamfer term and the gradient (flat `3N`, f64).
pub struct Evaluation {
    /// The weighted sum.
    pub value: f64,
    /// The Chamfer term alone.
    pub chamfer: f64,
    /// dE/dX', `x, y, z` per point.
    pub gradient: Vec<f64>,
}

impl<'a> FitObjective<'a> {
    /// Builds the template graph and reduces `partial` (see [`FitOptions`]).
    pub fn new(template: &'a [Vec3], partial: &[Vec3], options: FitOptions) -> Result<Self> {
        check_cloud("template points", template)?;
        check_cloud("partial target cloud", partial)?;
        for (name, w) in [
            ("ARAP weight", options.arap_weight),
            ("Laplacian weight", options.laplacian_weight),
        ] {
            if !(w >= 0.0 && w.is_finite()) {
                return Err(Error::invalid(
                    name,
                    format!("must be finite and >= 0, got {w}"),
                ));
            }
        }
        if options.max_partial_points == 0 || options.history == 0 {
            return Err(Error::invalid(
                "fit options",
                "max_partial_points and history must be at least 1",
            ));
        }
        let partial = if partial.len() > options.max_partial_points {
            farthest_point_sampling(partial, options.max_partial_points, 0)?
                .into_iter()
                .map(|i| partial[i as usize])
                .collect()
        } else {
            partial.to_vec()
        };
        Ok(FitObjective {
            template,
            partial,
            graph: Graph::knn(template, options.neighbors)?,
            options,
        })
    }

    /// The partial cloud the Chamfer term uses (after reduction).
    pub fn partial(&self) -> &[Vec3] {
        &self.partial
    }

    /// The objective and its gradient at `deformed`.
    pub fn evaluate(&self, deformed: &[Vec3]) -> Result<Evaluation> {
        if deformed.len() != self.template.len() {
            return Err(Error::invalid(
                "deformed points",
                format!(
                    "{} points for a {}-point template",
                    deformed.len(),
                    self.template.len()
                ),
            ));
        }
        let nearest = knn(deformed, &self.partial, 1)?;
        let mut gradient = vec![0.0; 3 * deformed.len()];
        let scale = 1.0 / self.partial.len() as f64;
        let mut chamfer = 0.0;
        for (p, &j) in self.partial.iter().zip(&nearest.indices) {
            let d = deformed[j as usize].as_dvec3() - p.as_dvec3();
            chamfer += d.length_squared();
            add(&mut gradient, j as usize, 2.0 * scale * d);
        }
        chamfer *= scale;
        let mut value = chamfer;
        let o = &self.options;
        if o.arap_weight > 0.0 {
            let e = arap_energy(&self.graph, self.template, deformed)?.energy;
            value += o.arap_weight * e.value;
            for (i, g) in e.gradient.iter().enumerate() {
                add(&mut gradient, i, o.arap_weight * g.as_dvec3());
            }
        }
        if o.laplacian_weight > 0.0 {
            let e = laplacian_energy(&self.graph, Some(self.template), deformed)?;
            value += o.laplacian_weight * e.value;
            for (i, g) in e.gradient.iter().enumerate() {
                add(&mut gradient, i, o.laplacian_weight * g.as_dvec3());
            }
        }
        Ok(Evaluation {
            value,
            chamfer,
            gradient,
        })
    }
}

fn add(gradient: &mut [f64], i: usize, g: DVec3) {
    gradient[3 * i] += g.x;
    gradient[3 * i + 1] += g.y;
    gradient[3 * i + 2] += g.z;
}

fn to_points(x: &[f64]) -> Vec<Vec3> {
    x.chunks_exact(3)
        .map(|c| Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32))
        .collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Deforms `template` onto `partial` (both in the same frame), starting from the
/// template itself; see the module documentation.
pub fn fit(template: &[Vec3], partial: &[Vec3], options: FitOptions) -> Result<Fit> {
    let objective = FitObjective::new(template, partial, options)?;
    minimise(&objective, template, options)
}

/// Refines a prediction `start` (N points in correspondence with `template`, e.g. the
/// network's) against `partial` (`model+fit`): the [`fit`] objective, its rest shape the
/// template, minimised from the template and from `start`; the lower energy wins, so the
/// result is never worse than `fit`'s by the objective, and a good prediction leads the
/// optimiser past the local minima the template start falls into. `initial_energy` is
/// the objective at `start`.
pub fn refine(
    template: &[Vec3],
    start: &[Vec3],
    partial: &[Vec3],
    options: FitOptions,
) -> Result<Fit> {
    check_cloud("starting points", start)?;
    let objective = FitObjective::new(template, partial, options)?;
    let from_template = minimise(&objective, template, options)?;
    let from_start = minimise(&objective, start, options)?;
    Ok(if from_start.energy <= from_template.energy {
        from_start
    } else {
        // The energy before refining is the prediction's, whichever start won.
        Fit {
            initial_energy: from_start.initial_energy,
            ..from_template
        }
    })
}

/// [`fit`]'s L-BFGS on `objective` from `start`, checking for a cancellation request
/// (`crate::cancel`) every iteration.
fn minimise(objective: &FitObjective<'_>, start: &[Vec3], options: FitOptions) -> Result<Fit> {
    let mut x: Vec<f64> = start
        .iter()
        .flat_map(|p| [p.x as f64, p.y as f64, p.z as f64])
        .collect();
    let mut current = objective.evaluate(start)?;
    let initial_energy = current.value;
    // L-BFGS memory: (s = step, y = gradient change, 1 / y.s).
    let mut memory: std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)> = Default::default();
    let mut iterations = 0;
    while iterations < options.iterations {
        crate::cancel::check()?;
        iterations += 1;
        let g = &current.gradient;
        // Two-loop recursion: d = -H g.
        let mut q = g.clone();
        let mut alphas = Vec::with_capacity(memory.len());
        for (s, y, rho) in memory.iter().rev() {
            let a = rho * dot(s, &q);
            q.iter_mut().zip(y).for_each(|(qi, yi)| *qi -= a * yi);
            alphas.push(a);
        }
        let gamma = memory.back().map_or(1.0, |(s, y, _)| {
            dot(s, y) / dot(y, y).max(f64::MIN_POSITIVE)
        });
        q.iter_mut().for_each(|v| *v *= gamma);
        for ((s, y, rho), a) in memory.iter().zip(alphas.iter().rev()) {
            let b = rho * dot(y, &q);
            q.iter_mut().zip(s).for_each(|(qi, si)| *qi += (a - b) * si);
        }
        let mut direction: Vec<f64> = q.into_iter().map(|v| -v).collect();
        let mut slope = dot(g, &direction);
        if !(slope < 0.0) || memory.is_empty() {
            // No curvature information yet, or not a descent direction: steepest
            // descent, scaled so the largest first move is 1% of the frame's diagonal.
            let largest = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if largest == 0.0 {
                break;
            }
            memory.clear();
            direction = g.iter().map(|v| -v * 0.01 / largest).collect();
            slope = dot(g, &direction);
        }
        // Armijo backtracking from the full step.
        let mut step = 1.0;
        let mut accepted = None;
        for _ in 0..40 {
            let trial: Vec<f64> = x
                .iter()
                .zip(&direction)
                .map(|(a, d)| a + step * d)
                .collect();
            let e = objective.evaluate(&to_points(&trial))?;
            if e.value <= current.value + 1e-4 * step * slope {
                accepted = Some((trial, e));
                break;
            }
            step *= 0.5;
        }
        let Some((trial, next)) = accepted else {
            break;
        };
        let s: Vec<f64> = trial.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = next
            .gradient
            .iter()
            .zip(&current.gradient)
            .map(|(a, b)| a - b)
            .collect();
        let sy = dot(&s, &y);
        // Keep the pair only under positive curvature (the Chamfer term's assignment
        // switches can break it).
        if sy > 1e-12 * dot(&s, &s).sqrt() * dot(&y, &y).sqrt() {
            if memory.len() == options.history {
                memory.pop_front();
            }
            memory.push_back((s, y, 1.0 / sy));
        }
        let decrease = current.value - next.value;
        x = trial;
        current = next;
        if decrease <= options.tolerance * current.value.abs().max(f64::MIN_POSITIVE) {
            break;
        }
    }
    Ok(Fit {
        points: to_points(&x),
        initial_energy,
        energy: current.value,
        chamfer: current.chamfer,
        iterations,
    })
}
