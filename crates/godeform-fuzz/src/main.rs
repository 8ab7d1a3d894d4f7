//! `godeform-fuzz`: fuzzes godeform's file readers on stable Rust (see the library's
//! docs). `godeform-fuzz run --seconds 600` is the long run of docs/RELIABILITY.md.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use godeform_fuzz::{supervise, targets};

#[derive(Parser)]
#[command(
    name = "godeform-fuzz",
    about = "Fuzz godeform's file readers on stable Rust"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fuzz targets one after another; exit 1 if any input panicked, crashed or hung.
    Run {
        /// Targets to run (all when none is named; `list` names them).
        targets: Vec<String>,
        /// Wall-clock seconds per target.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// At most this many inputs per target.
        #[arg(long, default_value_t = u64::MAX)]
        inputs: u64,
        /// The run's seed (input i is a function of it and i).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The worker's address-space limit, MiB.
        #[arg(long, default_value_t = 1024)]
        memory_mib: u64,
        /// Seconds one input may take before it counts as a hang.
        #[arg(long, default_value_t = 10.0)]
        hang_seconds: f64,
        /// Findings and reports go to <out>/<target>/, the summary to <out>/summary.json.
        #[arg(long, default_value = "target/fuzz")]
        out: PathBuf,
    },
    /// The targets and what they read.
    List,
    /// Runs saved inputs through a target in this process and reports each.
    Replay {
        /// The target.
        target: String,
        /// Input files.
        files: Vec<PathBuf>,
    },
    /// Runs inputs of a target for a supervisor (not for direct use).
    #[command(hide = true)]
    Worker {
        target: String,
        #[arg(long)]
        seed: u64,
        #[arg(long)]
        from: u64,
        #[arg(long)]
        to: u64,
        #[arg(long)]
        memory_mib: u64,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(clean) if clean => ExitCode::SUCCESS,
        Ok(_) => ExitCode::from(1),
        Err(e) => {
            eprintln!("godeform-fuzz: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Runs the command: whether nothing broke.
fn run(cli: Cli) -> Result<bool> {
    match cli.command {
        Cmd::List => {
            for t in targets::all() {
                println!("{:12} {}", t.name, t.about);
            }
            Ok(true)
        }
        Cmd::Worker {
            target,
            seed,
            from,
            to,
            memory_mib,
        } => {
            supervise::worker(&targets::find(&target)?, seed, from, to, memory_mib)?;
            Ok(true)
        }
        Cmd::Replay { target, files } => {
            let target = targets::find(&target)?;
            let mut clean = true;
            for file in files {
                let data = std::fs::read(&file)
                    .with_context(|| format!("{}: cannot read", file.display()))?;
                match godeform_fuzz::run_caught(&target, &data) {
                    None => println!("{}: ok", file.display()),
                    Some(message) => {
                        clean = false;
                        println!("{}: panic: {message}", file.display());
                    }
                }
            }
            Ok(clean)
        }
        Cmd::Run {
            targets: names,
            seconds,
            inputs,
            seed,
            memory_mib,
            hang_seconds,
            out,
        } => {
            let chosen = if names.is_empty() {
                targets::all()
            } else {
                names
                    .iter()
                    .map(|n| targets::find(n))
                    .collect::<Result<_>>()?
            };
            let settings = supervise::Settings {
                seed,
                seconds,
                max_inputs: inputs,
                memory_mib,
                hang_seconds,
                out: out.clone(),
            };
            let exe = std::env::current_exe().context("the path of godeform-fuzz itself")?;
            let mut reports = Vec::new();
            for target in &chosen {
                let report = supervise::run(&exe, target, &settings)?;
                println!(
                    "{:12} {:>10} inputs in {:>6.1} s ({:>7.0}/s), peak RSS {:>6.1} MiB, {} findings",
                    report.target,
                    report.inputs,
                    report.seconds,
                    report.inputs as f64 / report.seconds.max(1e-9),
                    report.peak_rss_kib as f64 / 1024.0,
                    report.findings.len()
                );
                reports.push(report);
            }
            let summary = serde_json::json!({
                "seed": seed,
                "seconds_per_target": seconds,
                "memory_mib": memory_mib,
                "targets": reports.iter().map(supervise::Report::to_json).collect::<Vec<_>>(),
            });
            let path = out.join("summary.json");
            std::fs::write(&path, serde_json::to_vec_pretty(&summary)?)
                .with_context(|| format!("{}: cannot write", path.display()))?;
            Ok(reports.iter().all(|r| r.findings.is_empty()))
        }
    }
}
