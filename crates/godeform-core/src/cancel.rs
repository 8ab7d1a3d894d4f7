//! Cancelling long computations: a process-wide request that the long solvers (EMD,
//! `fit`), the kd-tree's build and batch queries, the brute-force Chamfer kernel and
//! every op of the network's backends check (at least every few tens of milliseconds
//! of work) and answer with [`Error::Cancelled`]. The Python
//! bindings request it on Ctrl-C; a host program may call [`request`] from any thread
//! (a signal handler included: it only stores an atomic). A request stops every such
//! computation in flight until [`clear`] is called.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::{Error, Result};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Asks the computations in flight to stop at their next check.
pub fn request() {
    REQUESTED.store(true, Ordering::Relaxed);
}

/// Withdraws the request, so that later computations run.
pub fn clear() {
    REQUESTED.store(false, Ordering::Relaxed);
}

/// Whether a stop was requested (for loops that skip their remaining work, then
/// [`check`]).
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}

/// [`Error::Cancelled`] when a stop was requested.
pub fn check() -> Result<()> {
    if requested() {
        Err(Error::Cancelled)
    } else {
        Ok(())
    }
}
