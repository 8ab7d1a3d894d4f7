//! A fuzzer for godeform's file readers that runs on stable Rust.
//!
//! Each [`targets::Target`] parses bytes with the library's own reader. Inputs are made
//! from small valid seed files by stacked mutations ([`mutate`]: bit flips, hostile
//! integers over binary fields, hostile numbers in text, truncation, deletion, repeated
//! runs, splices, format words, random bytes); input `i` depends only on the run's seed
//! and `i`. The supervisor ([`supervise`]) runs the inputs in a worker process under a
//! memory limit (`RLIMIT_AS`) and a time limit per input, and records every panic,
//! abort (allocation failure included) and hang with the input that caused it.
//!
//! Without coverage feedback (which needs a nightly compiler here) this is mutation
//! fuzzing from seeds: it finds what bad bytes near valid files reach, which is where
//! the readers' size fields, counts and offsets live.

pub mod mutate;
pub mod supervise;
pub mod targets;

use std::panic::{AssertUnwindSafe, catch_unwind};

/// Runs `target` on `data` in this process: `None`, or the message of the panic it
/// raised or of the promise an accepted input broke.
pub fn run_caught(target: &targets::Target, data: &[u8]) -> Option<String> {
    match catch_unwind(AssertUnwindSafe(|| (target.run)(data))) {
        Ok(Ok(())) => None,
        Ok(Err(broken)) => Some(broken),
        Err(payload) => Some(
            payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                .unwrap_or_else(|| "a panic without a message".to_owned()),
        ),
    }
}
