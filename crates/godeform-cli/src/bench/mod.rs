//! `godeform bench`: throughput of the network's kernels and of the data pipeline,
//! each against a reference measured in the same run.

mod data;
mod kernels;
mod model;
mod salient;

use anyhow::Result;

/// Arguments of `godeform bench`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// Matmul, attention, propagation and row kernels at the model's sizes.
    Kernels(kernels::KernelArgs),
    /// Rendering (against parry ray casts), dataset generation and evaluation.
    Data(data::DataArgs),
    /// The network's per-image latency per stage, against the GEMM rate.
    Model(model::ModelArgs),
    /// The salient-object network of automatic masks, per operation.
    Salient(salient::SalientArgs),
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    match &args.what {
        What::Kernels(a) => kernels::run(a),
        What::Data(a) => data::run(a),
        What::Model(a) => model::run(a),
        What::Salient(a) => salient::run(a),
    }
}
