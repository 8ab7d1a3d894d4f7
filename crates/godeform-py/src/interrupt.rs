//! Long calls that Ctrl-C interrupts. The work runs on a scoped thread while the Python
//! thread waits without the GIL, checking for signals every [`POLL`]; on one, the work
//! is asked to stop (`godeform_core::cancel`: the EMD and `fit` solvers check it between
//! iterations), and once it has, the signal's exception (`KeyboardInterrupt`) is raised.

use std::sync::mpsc::{RecvTimeoutError, sync_channel};
use std::time::Duration;

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

/// How often a waiting call checks for signals.
const POLL: Duration = Duration::from_millis(20);

/// Work on fewer points than this runs inline on the calling thread (still without the
/// GIL): it ends within a few milliseconds, and a thread per call would cost more than
/// the smallest of these calls take.
const INLINE_POINTS: usize = 512;

/// The size network calls give [`interruptible`]: a forward pass takes tens of
/// milliseconds at least, so it always runs on a thread of its own.
pub const NETWORK: usize = usize::MAX;

/// Runs `work` on `points` points so that Ctrl-C interrupts it; see the module
/// documentation.
pub fn interruptible<T: Send>(
    py: Python<'_>,
    points: usize,
    work: impl FnOnce() -> T + Send,
) -> PyResult<T> {
    if points < INLINE_POINTS {
        return Ok(py.detach(work));
    }
    std::thread::scope(|scope| {
        let (sender, mut receiver) = sync_channel(1);
        scope.spawn(move || {
            // The receiver outlives the scope's threads, so the send cannot fail.
            let _ = sender.send(work());
        });
        loop {
            let (back, received) = py.detach(move || {
                let r = receiver.recv_timeout(POLL);
                (receiver, r)
            });
            receiver = back;
            match received {
                Ok(value) => return Ok(value),
                Err(RecvTimeoutError::Timeout) => {
                    if let Err(signal) = py.check_signals() {
                        godeform_core::cancel::request();
                        // The solvers stop at their next check; other work runs out.
                        let _ = py.detach(move || receiver.recv());
                        godeform_core::cancel::clear();
                        return Err(signal);
                    }
                }
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(PyRuntimeError::new_err("the computation's thread panicked"));
                }
            }
        }
    })
}
