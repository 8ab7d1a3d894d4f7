//! How results are reported: the output [`Format`] and the printers of the commands'
//! tables and summaries, each as text for people or as one JSON object on stdout for
//! machines; [`html`] writes the HTML report (`godeform report`, `eval --report`).

pub mod html;

use std::path::{Path, PathBuf};

use anyhow::Result;
use godeform_core::data::eval::{PairResult, Selection, Skipped, cell, pose_by_category};
use godeform_gpu::profile::StageTime;
use serde_json::json;

/// How results are printed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// For people.
    #[default]
    Text,
    /// One JSON object on stdout.
    Json,
}

/// One image's results of `godeform deform`.
pub struct DeformedImage {
    /// The input image.
    pub image: PathBuf,
    /// The deformed template written for it.
    pub out: PathBuf,
    /// `--mesh-out`: the deformed mesh written for it.
    pub mesh: Option<PathBuf>,
    /// Every file written for it (the PLY, mesh, mask, pose, picture, recording).
    pub files: Vec<PathBuf>,
    /// The template view the network took as primary.
    pub primary_view: usize,
    /// `--depth`: the refinement's energies.
    pub refinement: Option<serde_json::Value>,
    /// `--pose-out`: the file and what it holds.
    pub pose: Option<serde_json::Value>,
}

/// A run of `godeform deform`, as its summary reports it.
pub struct DeformRun<'a> {
    /// The backend's name.
    pub device: String,
    /// Flow steps per image.
    pub steps: usize,
    /// The weights' training steps (0 when they do not say).
    pub trained_steps: u64,
    /// Reading and preparing the template, s.
    pub template_seconds: f64,
    /// Deforming every image, s.
    pub seconds: f64,
    /// One per image, in order.
    pub images: &'a [DeformedImage],
    /// `--profile`: time and FLOPs per network stage (empty without it).
    pub stages: &'a [StageTime],
}

/// Prints the summary of a `godeform deform` run: per image where its result went, then
/// the timing (text; the stage profile as a table on stderr), or one JSON object.
pub fn print_deform_summary(format: Format, run: &DeformRun) -> Result<()> {
    let n = run.images.len() as f64;
    match format {
        Format::Json => {
            let results: Vec<_> = run
                .images
                .iter()
                .map(|d| json!({"image": d.image, "out": d.out, "mesh": d.mesh, "files": d.files, "primary_view": d.primary_view, "refinement": d.refinement, "pose": d.pose}))
                .collect();
            let stages: Vec<_> = run
                .stages
                .iter()
                .map(|t| json!({"stage": t.stage, "seconds": t.seconds, "gflop": t.flops as f64 / 1e9, "gflops": t.flops as f64 / t.seconds / 1e9}))
                .collect();
            outln!(
                "{}",
                json!({
                    "results": results, "device": run.device, "steps": run.steps,
                    "trained_steps": run.trained_steps, "template_seconds": run.template_seconds,
                    "seconds_per_image": run.seconds / n,
                    "profile": stages,
                })
            );
        }
        Format::Text => {
            print_stages(run.stages);
            for d in run.images {
                let refined = match &d.refinement {
                    Some(r) => format!(
                        ", refined against depth: energy {:.4e} -> {:.4e}",
                        r["energy_before"].as_f64().unwrap_or(f64::NAN),
                        r["energy"].as_f64().unwrap_or(f64::NAN)
                    ),
                    None => String::new(),
                };
                let posed = match &d.pose {
                    Some(p) => format!(
                        ", pose in {} (silhouette IoU {:.2})",
                        p["file"].as_str().unwrap_or("?"),
                        p["pose"]["silhouette_iou"].as_f64().unwrap_or(f64::NAN)
                    ),
                    None => String::new(),
                };
                let mesh = match &d.mesh {
                    Some(m) => format!(", mesh {}", m.display()),
                    None => String::new(),
                };
                outln!(
                    "{} -> {}{mesh} (primary view {}{refined}{posed})",
                    d.image.display(),
                    d.out.display(),
                    d.primary_view
                );
            }
            outln!(
                "{} images in {:.2} s ({:.0} ms each) on {}; template ready in {:.2} s",
                run.images.len(),
                run.seconds,
                1e3 * run.seconds / n,
                run.device,
                run.template_seconds
            );
        }
    }
    Ok(())
}

/// The stage profile as a Markdown table on stderr (nothing when empty).
fn print_stages(stages: &[StageTime]) {
    if stages.is_empty() {
        return;
    }
    eprintln!("| stage | ms | GFLOP | GFLOP/s |");
    eprintln!("|---|---:|---:|---:|");
    for t in stages {
        eprintln!(
            "| {} | {:.2} | {:.3} | {:.1} |",
            t.stage,
            t.seconds * 1e3,
            t.flops as f64 / 1e9,
            t.flops as f64 / t.seconds / 1e9
        );
    }
}

fn percent(share: Option<f64>) -> String {
    share.map_or("-".to_owned(), |a| format!("{:.1}", a * 100.0))
}

/// Prints Table 1 of `results` for the `wanted` methods (a column per split and
/// selection; per method with poses, their medians overall and per category) as text,
/// or as one JSON object with the skipped pairs and the results file; the skipped pairs
/// are named on stderr in text.
pub fn print_table(
    format: Format,
    wanted: &[String],
    selections: &[Selection],
    all: &[PairResult],
    skipped: &[Skipped],
    results: &Path,
) -> Result<()> {
    let columns: Vec<(bool, Selection)> = [true, false]
        .iter()
        .flat_map(|&seen| selections.iter().map(move |&s| (seen, s)))
        .collect();
    match format {
        Format::Json => {
            let table: Vec<_> = wanted
                .iter()
                .map(|m| {
                    let cells: Vec<_> = columns.iter().map(|&(seen, s)| json!({"seen": seen, "selection": s, "scores": cell(all, m, seen, s)})).collect();
                    json!({"method": m, "cells": cells})
                })
                .collect();
            let skipped: Vec<_> = skipped
                .iter()
                .map(|s| json!({"pair": s.what, "reason": s.reason}))
                .collect();
            outln!(
                "{}",
                json!({"table": table, "skipped": skipped, "results": results})
            );
        }
        Format::Text => {
            let head: Vec<String> = columns
                .iter()
                .map(|(seen, s)| {
                    format!(
                        "{} {:?}: CD x1e3 (mesh) / EMD x1e2 / S-IoU % / part acc % (ceiling %)",
                        if *seen { "seen" } else { "unseen" },
                        s
                    )
                    .to_lowercase()
                })
                .collect();
            outln!("| method | {} |", head.join(" | "));
            outln!("|---|{}", "---|".repeat(columns.len()));
            for m in wanted {
                let cells: Vec<String> = columns
                    .iter()
                    .map(|&(seen, s)| {
                        let c = cell(all, m, seen, s);
                        if c.pairs == 0 {
                            "-".into()
                        } else {
                            let mesh = match c.mesh_cd {
                                Some(m) => format!(" ({:.2})", m * 1e3),
                                None => String::new(),
                            };
                            format!(
                                "{:.2}{mesh} / {:.2} / {:.1} / {} ({}) ({} pairs)",
                                c.cd * 1e3,
                                c.emd * 1e2,
                                c.siou * 100.0,
                                percent(c.part_accuracy),
                                percent(c.part_ceiling),
                                c.pairs
                            )
                        }
                    })
                    .collect();
                outln!("| {m} | {} |", cells.join(" | "));
            }
            for m in wanted {
                let poses = pose_by_category(all, m);
                if poses.is_empty() {
                    continue;
                }
                let columns: Vec<String> = columns
                    .iter()
                    .map(|&(seen, s)| match cell(all, m, seen, s).pose {
                        Some(p) => format!(
                            "{} {:?} {:.1} deg / {:.1} % / {:.1} %",
                            if seen { "seen" } else { "unseen" },
                            s,
                            p.rotation_degrees,
                            p.translation * 100.0,
                            p.symmetric_distance * 100.0
                        )
                        .to_lowercase(),
                        None => "-".into(),
                    })
                    .collect();
                outln!(
                    "\n{m}: median pose errors (rotation / translation / ADD-S, both over the object's size): {}",
                    columns.join(", ")
                );
                outln!("| category | rotation (deg) | translation (%) | ADD-S (%) | pairs |");
                outln!("|---|---|---|---|---|");
                for (category, p) in poses {
                    outln!(
                        "| {category} | {:.1} | {:.1} | {:.1} | {} |",
                        p.rotation_degrees,
                        p.translation * 100.0,
                        p.symmetric_distance * 100.0,
                        p.pairs
                    );
                }
            }
            for s in skipped {
                eprintln!("skipped {}: {}", s.what, s.reason);
            }
            if !skipped.is_empty() {
                eprintln!("{} pairs could not be scored", skipped.len());
            }
        }
    }
    Ok(())
}
