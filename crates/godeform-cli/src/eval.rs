//! `godeform eval DATASET`: the paper's Table 1 for the methods asked for.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use godeform_core::dataset::read_manifest;
use godeform_core::eval::{
    EvalOptions, Method, Selection, cell, evaluate, planned_pairs, pose_by_category, test_targets,
};
use godeform_core::io::image::write_rgb;
use serde_json::json;

use crate::Format;
use crate::eval_model::{Network, Retrieval};
use crate::fit::{FitArgs, SilhouetteArgs};
use crate::report;
use crate::template::ModelArgs;

/// Arguments of `godeform eval`.
#[derive(clap::Args)]
pub struct Args {
    /// A dataset made by `godeform dataset generate` or `import`.
    dataset: PathBuf,
    /// Methods to score: `identity` (the template itself), `fit` (the classical
    /// baseline, see `godeform fit`), `model` (the network of --weights, default the
    /// embedded one, scored as `model@<digest of the weights>`; its predictions are kept
    /// in DATASET/eval/predictions/model@<digest>/), `model+fit` (the network's
    /// prediction refined against the target view's depth with fit's objective, from
    /// the prediction and from the template, the lower energy kept;
    /// `model@<digest>+fit`), `model+refine` (the network's prediction, its pose in the
    /// target view's camera estimated from the view's mask and the camera's intrinsics
    /// alone, then refined against the silhouette; `model@<digest>+refine`, with the
    /// pose errors against the view's camera) or `predictions:DIR` (one PLY per pair,
    /// DIR/<target>__<template>.ply). Repeatable.
    #[arg(long = "method", default_value = "identity")]
    methods: Vec<String>,
    /// Template selections: random, retrieved (by the network's encoder), oracle
    /// (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "random,oracle")]
    selection: Vec<String>,
    /// What `retrieved` compares the target image's global token with.
    #[arg(long, value_enum, default_value_t = Retrieval::Canonical)]
    retrieval: Retrieval,
    /// The network sees each target image isolated by its stored mask (views/00/mask.png),
    /// on white and framed as `godeform deform --mask` does, for datasets rendered with
    /// backgrounds (`--appearance random`); scored as `model@<digest>+mask`.
    #[arg(long)]
    mask: bool,
    /// The share of the isolated image that the object's larger side spans (with --mask).
    #[arg(long, default_value_t = godeform_model::isolate::TRAINING_FILL, requires = "mask")]
    mask_fill: f32,
    /// Euler steps of `--method model` (the paper: 1).
    #[arg(long, default_value_t = 1)]
    steps: usize,
    /// Only these categories (comma-separated).
    #[arg(long, value_delimiter = ',')]
    category: Vec<String>,
    /// Only seen or unseen categories.
    #[arg(long, value_enum)]
    split: Option<Split>,
    /// At most this many test targets per category.
    #[arg(long)]
    limit: Option<usize>,
    /// The JSON-lines file of per-pair results (appended to; a rerun resumes from it).
    #[arg(long)]
    results: Option<PathBuf>,
    /// Only every N-th target from the I-th (0-based), for spreading an evaluation over
    /// the jobs of a cluster scheduler; each shard writes its own results file.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Compute nothing: print the table of the results files already in
    /// DATASET/eval/ (for example the shards of one evaluation), merged.
    #[arg(long)]
    merge: bool,
    /// World radius of the S-IoU splats (canonical units).
    #[arg(long, default_value_t = 0.015)]
    splat_radius: f32,
    /// Settings of `--method fit` (and the shape prior of `model+refine`).
    #[command(flatten)]
    fit: FitArgs,
    /// Settings of `--method model+refine`.
    #[command(flatten)]
    silhouette: SilhouetteArgs,
    /// The network of `--method model` and `--selection retrieved`.
    #[command(flatten)]
    model: ModelArgs,
    /// Also a PNG grid of the first method that writes predictions (`model` or
    /// `predictions:DIR`): per category, its first test target under the first
    /// selection: target image, template, prediction, ground truth.
    #[arg(long, value_name = "PNG")]
    grid: Option<PathBuf>,
    /// Also one self-contained HTML report (see `godeform report`) of the results,
    /// showing the first method that writes predictions under the first selection.
    #[arg(long, value_name = "HTML")]
    report: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// A share as a percentage with one decimal, `-` when there is none.
fn percent(share: Option<f64>) -> String {
    share.map_or("-".to_owned(), |a| format!("{:.1}", a * 100.0))
}

/// The `--grid` PNG or `--report` HTML needs a method with stored predictions: the
/// first `model` or `predictions:DIR` method, its name and folder.
fn shown_method<'a>(methods: &'a [Method], flag: &str) -> Result<(&'a str, &'a std::path::Path)> {
    methods
        .iter()
        .find_map(|m| match m {
            Method::Predictions { name, dir } => Some((name.as_str(), dir.as_path())),
            _ => None,
        })
        .with_context(|| format!("{flag} needs --method model or predictions:DIR"))
}

/// Which categories to evaluate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Split {
    /// Categories seen in training (unseen test objects).
    Seen,
    /// Categories never seen in training.
    Unseen,
}

/// A method; `model` is scored from the PLY files `model` (its name and folder) receives.
fn parse_method(
    s: &str,
    fit: &FitArgs,
    silhouette: &SilhouetteArgs,
    model: &(String, PathBuf),
) -> Result<Method> {
    match s.split_once(':') {
        None if s == "identity" => Ok(Method::Identity),
        None if s == "fit" => Ok(Method::Fit(fit.options())),
        None if s == "model" => Ok(Method::Predictions {
            name: model.0.clone(),
            dir: model.1.clone(),
        }),
        None if s == "model+fit" => Ok(Method::FitFrom {
            name: format!("{}+fit", model.0),
            dir: model.1.clone(),
            options: fit.options(),
        }),
        None if s == "model+refine" => Ok(Method::RefineFrom {
            name: format!("{}+refine", model.0),
            dir: model.1.clone(),
            options: silhouette.options(fit),
        }),
        Some(("predictions", dir)) if !dir.is_empty() => Ok(Method::Predictions {
            name: s.to_owned(),
            dir: dir.into(),
        }),
        _ => bail!(
            "--method {s:?}: expected identity, fit, model, model+fit, model+refine or predictions:DIR"
        ),
    }
}

pub fn parse_selection(s: &str) -> Result<Selection> {
    match s {
        "random" => Ok(Selection::Random),
        "oracle" => Ok(Selection::Oracle),
        "retrieved" => Ok(Selection::Retrieved),
        _ => bail!("--selection {s:?}: expected random, retrieved or oracle"),
    }
}

/// Runs the command; exit code 1 when some pair could not be scored.
pub fn run(args: &Args) -> Result<ExitCode> {
    let manifest = read_manifest(&args.dataset)?;
    let shard = match &args.shard {
        Some(s) => {
            let parsed = s.split_once('/').and_then(|(i, n)| {
                Some((
                    i.trim().parse::<usize>().ok()?,
                    n.trim().parse::<usize>().ok()?,
                ))
            });
            match parsed {
                Some((i, n)) if n > 0 && i < n => Some((i, n)),
                _ => bail!("--shard {s:?}: expected I/N with 0 <= I < N"),
            }
        }
        None => None,
    };
    let eval_dir = args.dataset.join("eval");
    let selections: Vec<Selection> = args
        .selection
        .iter()
        .map(|s| parse_selection(s))
        .collect::<Result<_>>()?;
    let uses_model = args
        .methods
        .iter()
        .any(|m| m == "model" || m == "model+fit" || m == "model+refine");
    let mut network = if uses_model || selections.contains(&Selection::Retrieved) {
        if args.steps == 0 {
            bail!("--steps must be at least 1");
        }
        Some(Network::new(
            args.model.load(false)?.0,
            &args.dataset,
            args.mask.then_some(args.mask_fill),
        ))
    } else {
        None
    };
    // The network's results and predictions are named by its weights' digest (and the
    // flow steps), so those of other weights or steps are never taken for its own.
    let model_name = match (&network, args.steps) {
        (None, _) => String::new(),
        (Some(n), 1) => format!("model@{}", n.digest()),
        (Some(n), k) => format!("model@{}-{k}steps", n.digest()),
    };
    let model_name = match (args.mask, args.mask_fill) {
        (false, _) => model_name,
        (true, f) if f == godeform_model::isolate::TRAINING_FILL => format!("{model_name}+mask"),
        (true, f) => format!("{model_name}+mask{f}"),
    };
    let model = (
        model_name.clone(),
        eval_dir.join("predictions").join(&model_name),
    );
    let mut options = EvalOptions {
        shard,
        methods: args
            .methods
            .iter()
            .map(|m| parse_method(m, &args.fit, &args.silhouette, &model))
            .collect::<Result<_>>()?,
        selections,
        categories: args.category.clone(),
        seen: args.split.map(|s| s == Split::Seen),
        limit: args.limit,
        splat_radius: args.splat_radius,
        retrieved: Default::default(),
    };
    let results = args.results.clone().unwrap_or_else(|| match shard {
        Some((i, n)) => eval_dir.join(format!("results.shard{i}of{n}.jsonl")),
        None => eval_dir.join("results.jsonl"),
    });
    if let Some(net) = network.as_mut().filter(|_| !args.merge) {
        let targets = test_targets(&manifest, &options);
        if options.selections.contains(&Selection::Retrieved) {
            options.retrieved = net.retrieve(
                &manifest,
                &targets,
                args.retrieval,
                &eval_dir.join(
                    format!(
                        "retrieved-{:?}{}.json",
                        args.retrieval,
                        if args.mask { "+mask" } else { "" }
                    )
                    .to_lowercase(),
                ),
            )?;
        }
        if uses_model {
            let pairs = planned_pairs(&args.dataset, &manifest, &options);
            net.predict(&manifest, &pairs, args.steps, &model.1)?;
        }
    }
    let (all, skipped) = if args.merge {
        (crate::report::results_in(&eval_dir)?, Vec::new())
    } else {
        let bar = crate::progress_bar(0, "{bar:40} {pos}/{len} pairs, {eta} left");
        let out = evaluate(
            &args.dataset,
            &manifest,
            &options,
            &results,
            |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            },
        )?;
        bar.finish_and_clear();
        out
    };
    if let Some(path) = &args.grid {
        let (name, dir) = shown_method(&options.methods, "--grid")?;
        let selection = options.selections[0];
        let shown = report::shown_targets(&args.dataset, &manifest, &all, name, dir, selection)?;
        if shown.is_empty() {
            bail!("--grid: no results of {name} under {selection:?}");
        }
        write_rgb(path, &report::grid(&shown)?)?;
    }
    let wanted: Vec<String> = options.methods.iter().map(Method::name).collect();
    let all: Vec<_> = all
        .into_iter()
        .filter(|r| wanted.contains(&r.method) && options.selections.contains(&r.selection))
        .collect();
    if let Some(path) = &args.report {
        let shown = shown_method(&options.methods, "--report").ok();
        report::write(
            path,
            &args.dataset,
            &manifest,
            &all,
            &wanted[0],
            shown,
            options.selections[0],
        )?;
        note!("report: {}", path.display());
    }
    let columns: Vec<(bool, Selection)> = [true, false]
        .iter()
        .flat_map(|&seen| options.selections.iter().map(move |&s| (seen, s)))
        .collect();
    match args.format {
        Format::Json => {
            let table: Vec<_> = wanted
                .iter()
                .map(|m| {
                    let cells: Vec<_> = columns.iter().map(|&(seen, s)| json!({"seen": seen, "selection": s, "scores": cell(&all, m, seen, s)})).collect();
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
                        "{} {:?}: CD x1e3 / EMD x1e2 / S-IoU % / part acc % (ceiling %)",
                        if *seen { "seen" } else { "unseen" },
                        s
                    )
                    .to_lowercase()
                })
                .collect();
            outln!("| method | {} |", head.join(" | "));
            outln!("|---|{}", "---|".repeat(columns.len()));
            for m in &wanted {
                let cells: Vec<String> = columns
                    .iter()
                    .map(|&(seen, s)| {
                        let c = cell(&all, m, seen, s);
                        if c.pairs == 0 {
                            "-".into()
                        } else {
                            format!(
                                "{:.2} / {:.2} / {:.1} / {} ({}) ({} pairs)",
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
            for m in &wanted {
                let poses = pose_by_category(&all, m);
                if poses.is_empty() {
                    continue;
                }
                let columns: Vec<String> = columns
                    .iter()
                    .map(|&(seen, s)| match cell(&all, m, seen, s).pose {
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
            for s in &skipped {
                eprintln!("skipped {}: {}", s.what, s.reason);
            }
            if !skipped.is_empty() {
                eprintln!("{} pairs could not be scored", skipped.len());
            }
        }
    }
    Ok(if skipped.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
