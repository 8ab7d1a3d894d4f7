//! `godeform bench salient`: the salient-object network behind `deform --mask auto` on a
//! photo, per backend, with the time of each operation. The ratio against onnxruntime,
//! a Python package, is `benches/salient.py`'s (the same network on the same input).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use godeform_core::io::image::read_rgb;
use godeform_gpu::every_backend;
use godeform_gpu::profile::Counting;
use godeform_model::salient::{self, SalientNet};

/// Arguments of `godeform bench salient`.
#[derive(clap::Args)]
pub struct SalientArgs {
    /// The network's ONNX file [default: assets/salient/u2netp-godeform.onnx].
    #[arg(long)]
    model: Option<PathBuf>,
    /// The photo.
    #[arg(long, default_value = "assets/photos/coffee.png")]
    image: PathBuf,
    /// Timed runs after a warm-up (the best is reported).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Also the wgpu backend (on a software adapter such as lavapipe, minutes a mask).
    #[arg(long)]
    gpu: bool,
}

/// Runs the command.
pub fn run(args: &SalientArgs) -> Result<()> {
    let path = match &args.model {
        Some(p) => p.clone(),
        None => salient::default_weights()?,
    };
    let image = read_rgb(&args.image)?;
    let (mut backends, missing) = every_backend();
    if !args.gpu {
        backends.truncate(1);
    } else if let Some(e) = missing {
        eprintln!("godeform: no wgpu adapter ({e}): the CPU only");
    }
    println!(
        "{} on {} ({} x {}), best of {} after a warm-up\n",
        path.display(),
        args.image.display(),
        image.width,
        image.height,
        args.repeats.max(1)
    );
    for backend in backends {
        let counter = Arc::new(Counting::timing(backend.clone()));
        let net = SalientNet::open(&path, counter.clone())?;
        net.soft_mask(&image)?;
        let mut best = f64::INFINITY;
        let before = counter.op_times();
        let flops_before = counter.flops();
        for _ in 0..args.repeats.max(1) {
            let t = std::time::Instant::now();
            net.soft_mask(&image)?;
            best = best.min(t.elapsed().as_secs_f64());
        }
        let runs = args.repeats.max(1) as f64;
        let flops = (counter.flops() - flops_before) as f64 / runs;
        println!(
            "{}: {best:.3} s per mask ({:.1} GFLOP of convolutions, {:.1} GFLOP/s; times per op synchronised, so they add up to more)",
            backend.name(),
            flops * 1e-9,
            flops * 1e-9 / best
        );
        println!("| op | calls per mask | seconds per mask |\n|---|---:|---:|");
        let mut ops = counter.op_times();
        for o in &mut ops {
            if let Some(b) = before.iter().find(|b| b.op == o.op) {
                o.calls -= b.calls;
                o.seconds -= b.seconds;
            }
        }
        ops.sort_by(|a, b| b.seconds.total_cmp(&a.seconds));
        for o in ops.iter().filter(|o| o.calls > 0) {
            println!(
                "| {} | {:.0} | {:.3} |",
                o.op,
                o.calls as f64 / runs,
                o.seconds / runs
            );
        }
        println!();
    }
    println!("against onnxruntime (same input, same run): python benches/salient.py");
    Ok(())
}
