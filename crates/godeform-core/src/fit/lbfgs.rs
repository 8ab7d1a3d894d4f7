//! L-BFGS with an Armijo backtracking line search, for the smooth-almost-everywhere
//! objectives of the fitting methods ([`crate::fit`], [`crate::fit::silhouette`]): a flat
//! `f64` vector, an objective returning its value and gradient, a cancellation check
//! ([`crate::cancel`]) every iteration.

use std::collections::VecDeque;

use crate::error::{Error, Result};

/// Settings of [`minimise`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LbfgsOptions {
    /// At most this many iterations.
    pub iterations: usize,
    /// Stop when an iteration lowers the objective by less than this share of it.
    pub tolerance: f64,
    /// Number of (step, gradient change) pairs kept.
    pub history: usize,
    /// The largest coordinate move of a steepest-descent step (the first iteration's,
    /// and after a lost descent direction), in the variables' units.
    pub first_move: f64,
}

/// Where [`minimise`] stopped.
#[derive(Clone, Debug, PartialEq)]
pub struct Minimum {
    /// The variables.
    pub x: Vec<f64>,
    /// The objective at the start.
    pub initial_value: f64,
    /// The objective at `x`.
    pub value: f64,
    /// Iterations taken.
    pub iterations: usize,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Minimises `objective` (value and gradient at a point) from `start`. Every accepted
/// step lowers the value, so the result is never above the start's. A piecewise-smooth
/// objective (nearest-neighbour assignments) may break the curvature condition: such
/// pairs are not kept.
pub fn minimise(
    mut objective: impl FnMut(&[f64]) -> Result<(f64, Vec<f64>)>,
    start: Vec<f64>,
    options: LbfgsOptions,
) -> Result<Minimum> {
    if options.history == 0 || !(options.first_move > 0.0 && options.first_move.is_finite()) {
        return Err(Error::invalid(
            "L-BFGS options",
            "history must be at least 1 and the first move finite and > 0",
        ));
    }
    let mut x = start;
    let (mut value, mut gradient) = objective(&x)?;
    let initial_value = value;
    // Memory: (s = step, y = gradient change, 1 / y.s).
    let mut memory: VecDeque<(Vec<f64>, Vec<f64>, f64)> = VecDeque::new();
    let mut iterations = 0;
    while iterations < options.iterations {
        crate::cancel::check()?;
        iterations += 1;
        let g = &gradient;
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
            // descent, scaled so that the largest move is `first_move`.
            let largest = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if largest == 0.0 {
                break;
            }
            memory.clear();
            direction = g
                .iter()
                .map(|v| -v * options.first_move / largest)
                .collect();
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
            let (v, g) = objective(&trial)?;
            if v <= value + 1e-4 * step * slope {
                accepted = Some((trial, v, g));
                break;
            }
            step *= 0.5;
        }
        let Some((trial, next_value, next_gradient)) = accepted else {
            break;
        };
        let s: Vec<f64> = trial.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = next_gradient
            .iter()
            .zip(&gradient)
            .map(|(a, b)| a - b)
            .collect();
        let sy = dot(&s, &y);
        // Keep the pair only under positive curvature.
        if sy > 1e-12 * dot(&s, &s).sqrt() * dot(&y, &y).sqrt() {
            if memory.len() == options.history {
                memory.pop_front();
            }
            memory.push_back((s, y, 1.0 / sy));
        }
        let decrease = value - next_value;
        x = trial;
        value = next_value;
        gradient = next_gradient;
        if decrease <= options.tolerance * value.abs().max(f64::MIN_POSITIVE) {
            break;
        }
    }
    Ok(Minimum {
        x,
        initial_value,
        value,
        iterations,
    })
}
