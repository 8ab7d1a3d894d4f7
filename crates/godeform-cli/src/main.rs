//! The `godeform` command. Exit codes: 0 success, 2 an error (bad input, unreadable
//! file), with the cause on stderr.

mod bench;
mod dataset;
mod metrics;
mod shapes;

use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

/// Shape recovery by template deformation, and the geometry around it.
#[derive(Parser)]
#[command(name = "godeform", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Chamfer distance and EMD between two point clouds or meshes (PLY, OBJ, NPY).
    Metrics(metrics::Args),
    /// Benchmarks (`godeform bench kernels`).
    Bench(bench::Args),
    /// The procedural shape families (`godeform shapes sheet OUT.png`).
    Shapes(shapes::Args),
    /// Datasets (`godeform dataset generate OUT`).
    Dataset(dataset::Args),
}

/// How results are printed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// For people.
    #[default]
    Text,
    /// One JSON object on stdout.
    Json,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Metrics(args) => metrics::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Shapes(args) => shapes::run(&args),
        Command::Dataset(args) => dataset::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("godeform: error: {err:#}");
            ExitCode::from(2)
        }
    }
}
