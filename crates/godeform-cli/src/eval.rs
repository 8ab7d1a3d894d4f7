//! `godeform eval DATASET`: the paper's Table 1 for the methods asked for.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use godeform_core::data::dataset::read_manifest;
use godeform_core::data::eval::{
    EvalOptions, Method, Selection, evaluate, planned_pairs, test_targets,
};
use godeform_core::io::image::write_rgb;

use crate::Format;
use crate::eval_model::{EvalMask, Network, Retrieval};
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
    /// The network sees each target image isolated by a mask, on white and framed as
    /// `godeform deform --mask` does, for datasets rendered with backgrounds
    /// (`--appearance random`): `stored` (the default value), the view's stored mask
    /// (views/00/mask.png), scored as `model@<digest>+mask`; `auto`, the mask the
    /// salient-object network finds (`deform --mask auto`), scored as
    /// `model@<digest>+automask`.
    #[arg(long, value_enum, num_args = 0..=1, default_missing_value = "stored", value_name = "stored|auto")]
    mask: Option<EvalMask>,
    /// With --mask auto: the salient-object network's ONNX file [default:
    /// assets/salient/u2netp-godeform.onnx]; a network other than the default is named in the
    /// method (`+automask-<file stem>`).
    #[arg(long, value_name = "ONNX")]
    mask_model: Option<PathBuf>,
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
    /// Also one self-contained HTML report: the one `godeform report DATASET --show M
    /// --selection S` writes (every results file of DATASET/eval/, paired against
    /// identity), M the first method that writes predictions, S the first selection.
    #[arg(long, value_name = "HTML")]
    report: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// A share as a percentage with one decimal, `-` when there is none.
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

/// The network's method name: by its weights' digest, the flow steps and the masking,
/// so that results and predictions of other weights or settings are never taken for
/// its own.
fn model_name(network: &Network, args: &Args) -> String {
    let name = match args.steps {
        1 => format!("model@{}", network.digest()),
        k => format!("model@{}-{k}steps", network.digest()),
    };
    let Some(kind) = mask_suffix(args) else {
        return name;
    };
    match args.mask_fill {
        f if f == godeform_model::isolate::TRAINING_FILL => format!("{name}+{kind}"),
        f => format!("{name}+{kind}{f}"),
    }
}

/// How the masking is named: `mask` (stored), `automask`, or `automask-<stem>` with a
/// salient network other than the default; `None` without --mask.
fn mask_suffix(args: &Args) -> Option<String> {
    let mask = args.mask?;
    Some(match (&args.mask_model, mask) {
        (Some(m), EvalMask::Auto) => format!(
            "{}-{}",
            mask.suffix(),
            m.file_stem()
                .map_or("model".into(), |s| s.to_string_lossy())
        ),
        _ => mask.suffix().to_owned(),
    })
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
    let shard = args.shard.as_deref().map(crate::parse_shard).transpose()?;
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
            args.mask.map(|m| (m, args.mask_fill)),
            args.mask_model.clone(),
        ))
    } else {
        None
    };
    let model_name = network
        .as_ref()
        .map_or(String::new(), |n| model_name(n, args));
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
    // Before any prediction or pair: a bad option is one error (exit 2), not one per pair.
    options.check(&manifest)?;
    let results = args.results.clone().unwrap_or_else(|| match shard {
        Some((i, n)) => eval_dir.join(format!("results.shard{i}of{n}.jsonl")),
        None => eval_dir.join("results.jsonl"),
    });
    // What eval writes inside the dataset stays inside it (a linked eval/ or predictions/
    // folder is refused before anything is written).
    godeform_core::paths::confine(&args.dataset, &model.1)?;
    for output in [&args.grid, &args.report].into_iter().flatten() {
        godeform_core::paths::confine_if_inside(&args.dataset, output)?;
    }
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
                        mask_suffix(args).map_or(String::new(), |m| format!("+{m}"))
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
        (crate::report::html::results_in(&eval_dir)?, Vec::new())
    } else {
        let bar = crate::progress_bar(0, "scoring {bar:40} {pos}/{len} pairs, {eta} left");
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
    // Exactly the selection (the results files hold other runs' rows too).
    let wanted: Vec<String> = options.methods.iter().map(Method::name).collect();
    let targets = test_targets(&manifest, &options);
    let target_ids: std::collections::HashSet<&str> =
        targets.iter().map(|t| t.id.as_str()).collect();
    let all: Vec<_> = all
        .into_iter()
        .filter(|r| options.selects(r, &target_ids))
        .collect();
    if let Some(path) = &args.grid {
        let (name, dir) = shown_method(&options.methods, "--grid")?;
        let selection = options.selections[0];
        let shown =
            report::html::shown_targets(&args.dataset, &manifest, &all, name, dir, selection)?;
        if shown.is_empty() {
            bail!("--grid: no results of {name} under {selection:?}");
        }
        write_rgb(path, &report::html::grid(&shown)?)?;
    }
    if let Some(path) = &args.report {
        // The report `godeform report DATASET` writes: every results file of the eval
        // folder (when the results are kept there), paired against identity.
        let shown = shown_method(&options.methods, "--report").ok();
        let reported = if results.starts_with(&eval_dir) {
            crate::report::html::results_in(&eval_dir)?
        } else {
            all.clone()
        };
        report::html::write(
            path,
            &args.dataset,
            &manifest,
            &reported,
            report::html::DEFAULT_BASE,
            shown,
            options.selections[0],
        )?;
        note!("report: {}", path.display());
    }
    report::print_table(
        args.format,
        &wanted,
        &options.selections,
        &all,
        &skipped,
        &results,
    )?;
    Ok(if skipped.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
