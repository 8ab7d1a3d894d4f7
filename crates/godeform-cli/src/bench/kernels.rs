//! `godeform bench kernels`: the network's kernels at the model's sizes on every
//! available backend, as GFLOP/s (or GB/s) and as a fraction of a ceiling measured in
//! the same run (each backend's own large square matmul).

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use godeform_core::rng::Rng;
use godeform_gpu::{Attention, Backend, DeviceChoice, Matmul, Tensor, every_backend};
use serde_json::json;

use crate::Format;

/// Arguments of `godeform bench kernels`.
#[derive(clap::Args)]
pub struct KernelArgs {
    /// Seconds of repetitions per row (the best one is reported).
    #[arg(long, default_value_t = 1.0)]
    seconds: f64,
    /// The backend to measure: auto, cpu or gpu (also GODEFORM_DEVICE). Without either,
    /// every available backend: the CPU and any wgpu adapter, software adapters
    /// included (their numbers are CPU numbers and are labelled so).
    #[arg(long, value_name = "DEVICE")]
    device: Option<String>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// A benchmark job: the backend and the row's uploaded inputs in, the result out.
type Job = Box<dyn Fn(&dyn Backend, &[Tensor]) -> godeform_gpu::Result<Tensor>>;

/// One benchmark row: a name, the work it does (FLOPs or bytes), the shapes of its
/// random inputs (uploaded once, before timing), and the job.
struct Row {
    name: String,
    work: f64,
    unit: &'static str,
    shapes: Vec<Vec<usize>>,
    run: Job,
}

fn random(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.normal() as f32).collect()
}

/// The rows, the first being the ceiling: a square matmul of side `side`.
fn rows(side: usize) -> Vec<Row> {
    let flop = |m: usize, n: usize, k: usize| 2.0 * (m * n * k) as f64;
    vec![
        Row {
            name: format!("ceiling: matmul {side} x {side} x {side}"),
            work: flop(side, side, side),
            unit: "GFLOP/s",
            shapes: vec![vec![side, side], vec![side, side]],
            run: Box::new(|b, t| b.matmul(&t[0], &t[1], None, Matmul::default())),
        },
        Row {
            name: "linear: 1024 x 768 -> 768, bias".into(),
            work: flop(1024, 768, 768),
            unit: "GFLOP/s",
            shapes: vec![vec![1024, 768], vec![768, 768], vec![768]],
            run: Box::new(|b, t| {
                b.matmul(
                    &t[0],
                    &t[1],
                    Some(&t[2]),
                    Matmul {
                        trans_b: true,
                        ..Default::default()
                    },
                )
            }),
        },
        Row {
            name: "linear: 1024 x 768 -> 768, bias + GELU".into(),
            work: flop(1024, 768, 768),
            unit: "GFLOP/s",
            shapes: vec![vec![1024, 768], vec![768, 768], vec![768]],
            run: Box::new(|b, t| {
                let spec = Matmul {
                    trans_b: true,
                    activation: godeform_gpu::Activation::Gelu,
                    ..Default::default()
                };
                b.matmul(&t[0], &t[1], Some(&t[2]), spec)
            }),
        },
        Row {
            name: "matmul at attention's sizes: 8 x (1024 x 64 . 64 x 1024)".into(),
            work: 8.0 * flop(1024, 1024, 64),
            unit: "GFLOP/s",
            shapes: vec![vec![8, 1024, 64], vec![8, 1024, 64]],
            run: Box::new(|b, t| {
                b.matmul(
                    &t[0],
                    &t[1],
                    None,
                    Matmul {
                        trans_b: true,
                        ..Default::default()
                    },
                )
            }),
        },
        Row {
            name: "attention: 1024 q x 1024 k, 512 wide, 8 heads".into(),
            work: 2.0 * 2.0 * (1024.0 * 1024.0 * 512.0),
            unit: "GFLOP/s",
            shapes: vec![vec![1, 1024, 512], vec![1, 1024, 512], vec![1, 1024, 512]],
            run: Box::new(|b, t| {
                b.attention(
                    &t[0],
                    &t[1],
                    &t[2],
                    None,
                    Attention {
                        heads: 8,
                        scale: None,
                    },
                )
            }),
        },
        Row {
            name: "propagation: N 1024, M 512, 256-d geometry, 768-d features".into(),
            work: 2.0 * 1024.0 * 512.0 * (256.0 + 768.0),
            unit: "GFLOP/s",
            shapes: vec![vec![1, 1024, 256], vec![1, 512, 256], vec![1, 512, 768]],
            run: Box::new(|b, t| {
                godeform_model::geometry::propagate(b, &t[0], &t[1], &t[2], None, 0.1)
            }),
        },
        Row {
            name: "layer norm: 1024 x 768 (bytes read + written)".into(),
            work: 2.0 * 4.0 * 1024.0 * 768.0,
            unit: "GB/s",
            shapes: vec![vec![1024, 768], vec![768], vec![768]],
            run: Box::new(|b, t| b.layer_norm(&t[0], &t[1], &t[2], 1e-6)),
        },
        Row {
            name: "layer norm: 8192 x 32, tiny's width (bytes read + written)".into(),
            work: 2.0 * 4.0 * 8192.0 * 32.0,
            unit: "GB/s",
            shapes: vec![vec![8192, 32], vec![32], vec![32]],
            run: Box::new(|b, t| b.layer_norm(&t[0], &t[1], &t[2], 1e-6)),
        },
        Row {
            name: "softmax: 4096 x 256 (bytes read + written)".into(),
            work: 2.0 * 4.0 * 4096.0 * 256.0,
            unit: "GB/s",
            shapes: vec![vec![4096, 256]],
            run: Box::new(|b, t| b.softmax(&t[0])),
        },
    ]
}

/// Best time of a row over `seconds` of repetitions (at least 3) after a warm-up run.
fn time(backend: &dyn Backend, row: &Row, seconds: f64) -> Result<f64> {
    let context = || format!("{} on {}", row.name, backend.name());
    let mut rng = Rng::new(7);
    let inputs: Vec<Tensor> = row
        .shapes
        .iter()
        .map(|s| backend.upload(&random(&mut rng, s.iter().product()), s))
        .collect::<godeform_gpu::Result<_>>()
        .with_context(context)?;
    (row.run)(backend, &inputs).with_context(context)?;
    backend.synchronize()?;
    let (mut best, mut count, began) = (f64::INFINITY, 0, Instant::now());
    while count < 3 || began.elapsed().as_secs_f64() < seconds {
        let start = Instant::now();
        let out = (row.run)(backend, &inputs).with_context(context)?;
        backend.synchronize()?;
        best = best.min(start.elapsed().as_secs_f64());
        drop(out);
        count += 1;
    }
    Ok(best)
}

/// Runs `godeform bench kernels`.
pub fn run(args: &KernelArgs) -> Result<()> {
    // The ceiling's side: 2048 on real hardware; a software adapter gets 1024 (its
    // 2048-cube product takes over 20 s).
    let chosen = match &args.device {
        Some(d) => Some(d.parse::<DeviceChoice>()?),
        None if std::env::var_os("GODEFORM_DEVICE").is_some() => Some(DeviceChoice::from_env()?),
        None => None,
    };
    let mut backends: Vec<Arc<dyn Backend>> = Vec::new();
    match chosen {
        Some(choice) => backends.push(choice.open()?),
        None => {
            let (every, missing) = every_backend();
            if let Some(e) = missing {
                eprintln!("godeform: {e}; benchmarking the CPU only");
            }
            backends = every;
        }
    }
    let software = backends.iter().any(|b| b.is_software());
    let backends: Vec<(Arc<dyn Backend>, usize)> = backends
        .into_iter()
        .map(|b| (b.clone(), if b.is_software() { 1024 } else { 2048 }))
        .collect();
    let mut results = Vec::new();
    for (backend, side) in &backends {
        let mut ceiling = None;
        for row in rows(*side) {
            let seconds = time(backend.as_ref(), &row, args.seconds)?;
            let rate = row.work / seconds / 1e9;
            let fraction = if row.unit == "GFLOP/s" {
                ceiling.map(|c| rate / c)
            } else {
                None
            };
            if ceiling.is_none() {
                ceiling = Some(rate);
            }
            results.push(json!({
                "backend": backend.name(),
                "kernel": row.name,
                "seconds": seconds,
                "rate": rate,
                "unit": row.unit,
                "of_ceiling": fraction,
            }));
        }
    }
    match args.format {
        Format::Json => outln!("{}", serde_json::Value::Array(results)),
        Format::Text => {
            outln!("| backend | kernel | time | rate | of ceiling |");
            outln!("|---|---|---:|---:|---:|");
            for r in &results {
                let fraction = r["of_ceiling"]
                    .as_f64()
                    .map_or("".to_owned(), |f| format!("{:.0}%", f * 100.0));
                outln!(
                    "| {} | {} | {:.3} ms | {:.1} {} | {} |",
                    r["backend"].as_str().unwrap_or(""),
                    r["kernel"].as_str().unwrap_or(""),
                    r["seconds"].as_f64().unwrap_or(0.0) * 1e3,
                    r["rate"].as_f64().unwrap_or(0.0),
                    r["unit"].as_str().unwrap_or(""),
                    fraction
                );
            }
            if software {
                outln!(
                    "\nThe wgpu rows ran on a software adapter: they are CPU numbers, not GPU numbers."
                );
            }
        }
    }
    Ok(())
}
