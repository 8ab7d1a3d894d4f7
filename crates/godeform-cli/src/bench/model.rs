//! `godeform bench model`: per-image latency of the network (template prepared and
//! cached, as in `godeform deform`) per stage, with each stage's FLOPs and its rate as
//! a fraction of the backend's GEMM rate measured in the same run (a 2048-cube matmul),
//! and the process's peak memory. Weights are random: speed does not depend on them.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use godeform_core::data::shapes::{Category, generate};
use godeform_core::geometry::sampling::sample_surface;
use godeform_core::rng::Rng;
use godeform_gpu::profile::{Counting, Profiler, StageTime};
use godeform_gpu::{Backend, DeviceChoice, Matmul};
use godeform_model::{GoDeform, ModelConfig, PreparedTemplate};
use serde_json::{Value, json};

use crate::Format;

/// Arguments of `godeform bench model`.
#[derive(clap::Args)]
pub struct ModelArgs {
    /// Network configs (JSON; the presets are in assets/configs/).
    #[arg(long = "config", default_values = ["assets/configs/tiny.json", "assets/configs/paper.json"])]
    configs: Vec<PathBuf>,
    /// Backend: auto, cpu or gpu (also GODEFORM_DEVICE; default cpu).
    #[arg(long, value_name = "DEVICE")]
    device: Option<String>,
    /// Seconds of repetitions per config (the fastest run is reported, at least 3).
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    /// Also time every operation of the network, per stage (the backend synchronised
    /// after each: on a GPU this adds a submission per operation, so stage times grow).
    #[arg(long)]
    ops: bool,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// The process's peak resident memory, MiB (Linux; `None` elsewhere).
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// A prepared template of the network's sizes with random view features (every view
/// sees M distinct points) and its points' geometric features, as a cache keeps them.
fn synthetic_template(model: &GoDeform) -> Result<PreparedTemplate> {
    let c = &model.config;
    let (n, k, m, d) = (
        c.template.num_points,
        c.template.num_views,
        c.template.num_visible,
        c.encoder.hidden_size,
    );
    let points = sample_surface(&generate(Category::Chair, 0)?.mesh, n, 0)?.positions;
    let mut rng = Rng::new(1);
    let mut random = |len: usize| (0..len).map(|_| rng.normal() as f32).collect::<Vec<f32>>();
    let cams = model.template_cameras()?;
    let geometry = Some(model.geometry_features(&points)?);
    Ok(PreparedTemplate {
        source_index: (0..points.len() as u32).collect(),
        points,
        world_from_camera: cams.iter().map(|c| c.world_from_camera.to_rows()).collect(),
        global_tokens: random(k * d),
        visible_index: (0..k)
            .flat_map(|v| (0..m).map(move |i| ((i * 7 + v) % n) as u32))
            .collect(),
        visible_mask: vec![true; k * m],
        visible_features: random(k * m * d),
        geometry,
        parts: None,
    })
}

/// The best time of a 2048-cube matmul on `backend`, as GFLOP/s.
fn gemm_rate(backend: &dyn Backend) -> Result<f64> {
    let side = 2048;
    let data: Vec<f32> = (0..side * side)
        .map(|i| ((i % 17) as f32 - 8.0) * 0.01)
        .collect();
    let a = backend.upload(&data, &[side, side])?;
    let mut best = f64::INFINITY;
    for _ in 0..4 {
        let start = Instant::now();
        drop(backend.matmul(&a, &a, None, Matmul::default())?);
        backend.synchronize()?;
        best = best.min(start.elapsed().as_secs_f64());
    }
    Ok(2.0 * (side * side * side) as f64 / best / 1e9)
}

/// One image through the network: target encoding, condition, one flow step.
fn run_once(
    model: &GoDeform,
    profiler: &Profiler,
    template: &PreparedTemplate,
    pixels: &[f32],
) -> Result<Vec<StageTime>> {
    let b = model.backend();
    let s = model.config.encoder.image_size;
    profiler.start()?;
    // On the pool, as `Pipeline::deform_images` runs.
    godeform_gpu::on_pool(|| {
        let encoded = model.encoder.forward(&b.upload(pixels, &[1, 3, s, s])?)?;
        let global = b.download(&encoded.global)?;
        model.mark("encode target")?;
        let c = model.condition(&[template], &encoded.patches, &global)?;
        model.deform(&[template], &c, 1)?;
        model.mark("output")
    })?;
    Ok(profiler.take())
}

/// Runs `godeform bench model`.
pub fn run(args: &ModelArgs) -> Result<()> {
    let choice = match &args.device {
        Some(d) => d.parse::<DeviceChoice>()?,
        None if std::env::var_os("GODEFORM_DEVICE").is_some() => DeviceChoice::from_env()?,
        None => DeviceChoice::Cpu,
    };
    let backend = crate::open_backend(choice)?;
    let gemm = gemm_rate(backend.as_ref())?;
    let mut rows = Vec::new();
    for path in &args.configs {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let config = ModelConfig::from_json(&text, &path.display().to_string())?;
        let counter = Arc::new(match args.ops {
            true => Counting::timing(backend.clone()),
            false => Counting::new(backend.clone()),
        });
        let mut model = GoDeform::synthetic(config, 0, counter.clone())?;
        let profiler = Arc::new(Profiler::new(counter));
        model.set_profiler(profiler.clone());
        let template = synthetic_template(&model)?;
        let s = model.config.encoder.image_size;
        let mut rng = Rng::new(2);
        let pixels: Vec<f32> = (0..3 * s * s).map(|_| rng.normal() as f32).collect();
        run_once(&model, &profiler, &template, &pixels)?;
        let (mut best, mut runs, began) = (None::<Vec<StageTime>>, 0, Instant::now());
        while runs < 3 || began.elapsed().as_secs_f64() < args.seconds {
            let stages = run_once(&model, &profiler, &template, &pixels)?;
            let total: f64 = stages.iter().map(|t| t.seconds).sum();
            if best
                .as_ref()
                .is_none_or(|b| total < b.iter().map(|t| t.seconds).sum::<f64>())
            {
                best = Some(stages);
            }
            runs += 1;
        }
        // What one image asks of a GPU driver (the stage marks synchronise, so each
        // stage ends a submission).
        let counts = match backend.gpu_counts() {
            Some(before) => {
                run_once(&model, &profiler, &template, &pixels)?;
                backend.gpu_counts().map(|after| after.since(&before))
            }
            None => None,
        };
        let stages = best.unwrap_or_default();
        let total: f64 = stages.iter().map(|t| t.seconds).sum();
        let flops: u64 = stages.iter().map(|t| t.flops).sum();
        let stage_rows: Vec<Value> = stages
            .iter()
            .map(|t| {
                let rate = t.flops as f64 / t.seconds / 1e9;
                let ops: Vec<Value> = t.ops.iter().map(|o| json!({"op": o.op, "calls": o.calls, "ms": o.seconds * 1e3})).collect();
                json!({"stage": t.stage, "ms": t.seconds * 1e3, "gflop": t.flops as f64 / 1e9, "gflops": rate, "of_gemm": rate / gemm, "ops": ops})
            })
            .collect();
        rows.push(json!({
            "config": model.config.name, "device": backend.name(), "ms_per_image": total * 1e3,
            "gflop": flops as f64 / 1e9, "of_gemm": flops as f64 / total / 1e9 / gemm,
            "gemm_gflops": gemm, "peak_rss_mib": peak_rss_mib(), "stages": stage_rows,
            "gpu_per_image": counts.map(|c| json!({
                "dispatches": c.dispatches, "submissions": c.submissions,
                "storage_buffers_created": c.storage_buffers,
                "table_buffers_created": c.tables, "readbacks": c.readbacks,
            })),
        }));
    }
    match args.format {
        Format::Json => outln!("{}", Value::Array(rows)),
        Format::Text => {
            for r in &rows {
                outln!(
                    "\n{} on {}: {:.1} ms per image, {:.2} GFLOP, {:.0}% of the GEMM rate ({:.1} GFLOP/s); peak RSS {:.0} MiB",
                    r["config"].as_str().unwrap_or(""),
                    r["device"].as_str().unwrap_or(""),
                    r["ms_per_image"].as_f64().unwrap_or(0.0),
                    r["gflop"].as_f64().unwrap_or(0.0),
                    100.0 * r["of_gemm"].as_f64().unwrap_or(0.0),
                    r["gemm_gflops"].as_f64().unwrap_or(0.0),
                    r["peak_rss_mib"].as_f64().unwrap_or(f64::NAN),
                );
                if let Some(c) = r["gpu_per_image"].as_object() {
                    let n = |k: &str| c.get(k).and_then(Value::as_u64).unwrap_or(0);
                    outln!(
                        "per image: {} dispatches in {} submissions, {} readbacks; {} storage and {} index-table buffers created",
                        n("dispatches"),
                        n("submissions"),
                        n("readbacks"),
                        n("storage_buffers_created"),
                        n("table_buffers_created")
                    );
                }
                outln!("| stage | ms | GFLOP | GFLOP/s | of GEMM |");
                outln!("|---|---:|---:|---:|---:|");
                for s in r["stages"].as_array().into_iter().flatten() {
                    outln!(
                        "| {} | {:.2} | {:.3} | {:.1} | {:.0}% |",
                        s["stage"].as_str().unwrap_or(""),
                        s["ms"].as_f64().unwrap_or(0.0),
                        s["gflop"].as_f64().unwrap_or(0.0),
                        s["gflops"].as_f64().unwrap_or(0.0),
                        100.0 * s["of_gemm"].as_f64().unwrap_or(0.0)
                    );
                }
                if args.ops {
                    outln!("\n| stage | op | calls | ms | of stage |");
                    outln!("|---|---|---:|---:|---:|");
                    for s in r["stages"].as_array().into_iter().flatten() {
                        let stage_ms = s["ms"].as_f64().unwrap_or(0.0);
                        for o in s["ops"].as_array().into_iter().flatten() {
                            let ms = o["ms"].as_f64().unwrap_or(0.0);
                            outln!(
                                "| {} | {} | {} | {:.2} | {:.0}% |",
                                s["stage"].as_str().unwrap_or(""),
                                o["op"].as_str().unwrap_or(""),
                                o["calls"].as_u64().unwrap_or(0),
                                ms,
                                100.0 * ms / stage_ms.max(1e-12)
                            );
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
