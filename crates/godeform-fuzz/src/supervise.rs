//! The supervisor and its worker. The worker (`godeform-fuzz worker`, a process of its
//! own under a memory limit) runs inputs `from..to` of a target and writes one line per
//! input to stdout: `done <i>`, `panic <i> <message>` before it for a panic, and
//! `rss <KiB>` (its peak resident memory) now and then. The supervisor reads those
//! lines; when the worker dies (an abort, a failed allocation, a signal) or stops
//! answering for longer than the hang limit, the input after the last one done is the
//! culprit: it is rebuilt from its index, saved, and a new worker goes on after it.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde_json::json;

use crate::mutate;
use crate::targets::Target;

/// How a run is bounded and where its findings go.
#[derive(Clone, Debug)]
pub struct Settings {
    /// The run's seed: with it, input `i` is fixed.
    pub seed: u64,
    /// Wall-clock seconds for the target.
    pub seconds: f64,
    /// At most this many inputs (seeds included).
    pub max_inputs: u64,
    /// The worker's address-space limit, MiB: an allocation beyond it fails, which
    /// Rust turns into an abort that is recorded as a crash.
    pub memory_mib: u64,
    /// Seconds one input may take before it counts as a hang.
    pub hang_seconds: f64,
    /// Findings are written to `<out>/<target>/`.
    pub out: PathBuf,
}

/// One input that broke a promise: its index, what happened, and the file holding it.
#[derive(Clone, Debug)]
pub struct Finding {
    /// The input's index in the run.
    pub index: u64,
    /// `"panic"` (a panic, or a promise an accepted input broke), `"crash"` (the worker
    /// died: an abort, a failed allocation, a signal) or `"hang"`.
    pub kind: &'static str,
    /// The panic message, or the worker's exit status and the end of its stderr.
    pub detail: String,
    /// Where the input was saved.
    pub file: PathBuf,
}

/// The outcome of one target's run.
#[derive(Clone, Debug)]
pub struct Report {
    /// The target's name.
    pub target: &'static str,
    /// Inputs run (findings included).
    pub inputs: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// The largest peak resident memory any of its workers reported, KiB.
    pub peak_rss_kib: u64,
    /// What broke.
    pub findings: Vec<Finding>,
}

impl Report {
    /// The report as JSON.
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "target": self.target,
            "inputs": self.inputs,
            "seconds": self.seconds,
            "inputs_per_second": self.inputs as f64 / self.seconds.max(1e-9),
            "peak_rss_mib": self.peak_rss_kib as f64 / 1024.0,
            "findings": self.findings.iter().map(|f| json!({
                "index": f.index, "kind": f.kind, "detail": f.detail, "file": f.file,
            })).collect::<Vec<_>>(),
        })
    }
}

/// The worker: runs inputs `from..to` of `target` in this process under an address
/// space of `memory_mib` MiB, reporting on stdout as the module describes.
pub fn worker(target: &Target, seed: u64, from: u64, to: u64, memory_mib: u64) -> Result<()> {
    let seeds = (target.seeds)().with_context(|| format!("{}: building the seeds", target.name))?;
    anyhow::ensure!(!seeds.is_empty(), "{}: no seeds", target.name);
    limit_address_space(memory_mib)?;
    // Panics are reported on stdout, one line each; the default hook's stderr text for
    // thousands of them would only bury a crash's message.
    std::panic::set_hook(Box::new(|_| {}));
    let mut out = std::io::stdout().lock();
    writeln!(out, "rss {}", peak_rss_kib())?;
    for i in from..to {
        let data = mutate::input(&seeds, target.tokens, seed, i);
        if let Some(message) = crate::run_caught(target, &data) {
            writeln!(out, "panic {i} {}", message.replace('\n', " | "))?;
        }
        writeln!(out, "done {i}")?;
        if i % 1024 == 0 {
            writeln!(out, "rss {}", peak_rss_kib())?;
        }
    }
    writeln!(out, "rss {}", peak_rss_kib())?;
    Ok(())
}

/// Sets this process's `RLIMIT_AS` to `mib` MiB.
fn limit_address_space(mib: u64) -> Result<()> {
    let bytes = mib.saturating_mul(1 << 20);
    let limit = libc::rlimit {
        rlim_cur: bytes,
        rlim_max: bytes,
    };
    // SAFETY: setrlimit reads the struct it is given and nothing else.
    let rc = unsafe { libc::setrlimit(libc::RLIMIT_AS, &limit) };
    anyhow::ensure!(
        rc == 0,
        "setrlimit(RLIMIT_AS, {mib} MiB): {}",
        std::io::Error::last_os_error()
    );
    Ok(())
}

/// This process's peak resident memory (`VmHWM`), KiB; 0 where /proc does not say.
fn peak_rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

/// A worker process and the lines it writes.
struct Worker {
    child: Child,
    lines: Receiver<String>,
    stderr: std::thread::JoinHandle<Vec<u8>>,
}

impl Worker {
    fn start(exe: &Path, target: &str, settings: &Settings, from: u64) -> Result<Worker> {
        let mut child = Command::new(exe)
            .args(["worker", target])
            .args(["--seed", &settings.seed.to_string()])
            .args(["--from", &from.to_string()])
            .args(["--to", &settings.max_inputs.to_string()])
            .args(["--memory-mib", &settings.memory_mib.to_string()])
            .env("RUST_BACKTRACE", "0")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("{}: cannot start a worker", exe.display()))?;
        let stdout = child.stdout.take().context("the worker's stdout")?;
        let mut stderr = child.stderr.take().context("the worker's stderr")?;
        let (send, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if send.send(line).is_err() {
                    return;
                }
            }
        });
        let stderr = std::thread::spawn(move || {
            let mut buf = Vec::new();
            let _ = stderr.read_to_end(&mut buf);
            buf
        });
        Ok(Worker {
            child,
            lines,
            stderr,
        })
    }

    /// Kills the worker (if it still runs) and returns how it ended and the first
    /// kilobyte of its stderr (the message of what killed it).
    fn end(mut self) -> String {
        let _ = self.child.kill();
        let status = self
            .child
            .wait()
            .map_or_else(|e| format!("wait failed: {e}"), |s| s.to_string());
        let stderr = self.stderr.join().unwrap_or_default();
        let head = String::from_utf8_lossy(&stderr[..stderr.len().min(1024)]);
        format!("{status}; stderr: {}", head.trim())
    }
}

/// Runs `target` for `settings.seconds` (or `settings.max_inputs` inputs) in workers
/// started from the executable `exe`, printing progress on stderr.
pub fn run(exe: &Path, target: &Target, settings: &Settings) -> Result<Report> {
    let seeds = (target.seeds)().with_context(|| format!("{}: building the seeds", target.name))?;
    let dir = settings.out.join(target.name);
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let began = Instant::now();
    let deadline = began + Duration::from_secs_f64(settings.seconds);
    let hang = Duration::from_secs_f64(settings.hang_seconds);
    let mut report = Report {
        target: target.name,
        inputs: 0,
        seconds: 0.0,
        peak_rss_kib: 0,
        findings: Vec::new(),
    };
    // Input `i` rebuilt from its index and saved as a finding of `kind`.
    let culprit = |i: u64, kind: &'static str, detail: String| {
        save(
            &dir,
            i,
            kind,
            detail,
            &mutate::input(&seeds, target.tokens, settings.seed, i),
        )
    };
    let mut next = 0u64;
    let mut last_progress = began;
    'workers: while next < settings.max_inputs && Instant::now() < deadline {
        let worker = Worker::start(exe, target.name, settings, next)?;
        let mut waited = Duration::ZERO;
        loop {
            let now = Instant::now();
            if now >= deadline {
                worker.end();
                break 'workers;
            }
            if now.duration_since(last_progress) >= Duration::from_secs(10) {
                last_progress = now;
                eprintln!(
                    "{}: {} inputs in {:.0} s, {} findings",
                    target.name,
                    report.inputs,
                    now.duration_since(began).as_secs_f64(),
                    report.findings.len()
                );
            }
            let step = Duration::from_millis(200).min(deadline - now);
            match worker.lines.recv_timeout(step) {
                Ok(line) => {
                    waited = Duration::ZERO;
                    let mut parts = line.splitn(3, ' ');
                    let (word, number) = (
                        parts.next(),
                        parts.next().and_then(|n| n.parse::<u64>().ok()),
                    );
                    match (word, number) {
                        (Some("done"), Some(i)) => {
                            report.inputs += 1;
                            next = i + 1;
                        }
                        (Some("panic"), Some(i)) => {
                            let detail = parts.next().unwrap_or("").to_owned();
                            report.findings.push(culprit(i, "panic", detail)?);
                        }
                        (Some("rss"), Some(kib)) => {
                            report.peak_rss_kib = report.peak_rss_kib.max(kib)
                        }
                        _ => anyhow::bail!("{}: a worker wrote {line:?}", target.name),
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    waited += step;
                    if waited >= hang {
                        let detail = format!("no answer in {:.1} s", settings.hang_seconds);
                        worker.end();
                        report.findings.push(culprit(next, "hang", detail)?);
                        report.inputs += 1;
                        next += 1;
                        continue 'workers;
                    }
                }
                Err(RecvTimeoutError::Disconnected) => {
                    let ended = worker.end();
                    if next >= settings.max_inputs {
                        break 'workers;
                    }
                    report.findings.push(culprit(next, "crash", ended)?);
                    report.inputs += 1;
                    next += 1;
                    continue 'workers;
                }
            }
        }
    }
    report.seconds = began.elapsed().as_secs_f64();
    let path = dir.join("report.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&report.to_json())?)
        .with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(report)
}

/// Writes input `index` to `<dir>/<kind>-<index>.bin`.
fn save(
    dir: &Path,
    index: u64,
    kind: &'static str,
    detail: String,
    data: &[u8],
) -> Result<Finding> {
    let file = dir.join(format!("{kind}-{index}.bin"));
    std::fs::write(&file, data).with_context(|| format!("{}: cannot write", file.display()))?;
    eprintln!("{}: {kind} on input {index}: {detail}", file.display());
    Ok(Finding {
        index,
        kind,
        detail,
        file,
    })
}
