//! The paper's data and its evaluation: the procedural part-based shapes ([`shapes`]),
//! the dataset protocol on generated or imported shapes ([`dataset`], feature `io`), how
//! its renders look ([`appearance`], feature `io`) and
//! the evaluation of deformations on a dataset ([`eval`], features `io`, `arap` and
//! `parry`).

#[cfg(feature = "io")]
pub mod appearance;
#[cfg(feature = "io")]
pub mod dataset;
#[cfg(all(feature = "io", feature = "arap", feature = "parry"))]
pub mod eval;
pub mod shapes;
