//! The result report (`godeform report DATASET`, `godeform eval --report`): one
//! self-contained HTML file that opens without a network. It holds Table 1, the paired
//! differences against a base method, per-category bars, the qualitative grid, and an
//! interactive 3D view (drag to orbit, wheel to zoom) of the template, prediction and
//! ground truth of each shown target, points coloured by correspondence. The viewer is
//! a few lines of canvas 2D script of our own (`report.html`), nothing fetched.
//!
//! The shown targets are those of `--grid`: per category the first test target scored
//! by the shown method under the shown selection.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use base64::Engine;
use godeform_core::TriMesh;
use godeform_core::Vec3;
use godeform_core::data::dataset::{Manifest, read_manifest, shape_dir};
use godeform_core::data::eval::{PairResult, Selection, cell, merge_results, paired};
use godeform_core::geometry::frame::Aabb;
use godeform_core::geometry::mesh_deform::{BoundMesh, MeshDeformOptions};
use godeform_core::io::camera_json::read_camera;
use godeform_core::io::image::{encode_rgb, read_rgb};
use godeform_core::io::ply::read_ply;
use godeform_core::render::Image;
use godeform_core::render::camera::Camera;
use serde_json::json;

use crate::caption::labelled;
use crate::outputs::{
    Deformation, correspondence_colors, deformed_surface, resized, side_by_side, stacked, tiles,
};

/// Arguments of `godeform report`.
#[derive(clap::Args)]
pub struct Args {
    /// A dataset with results of `godeform eval` in DATASET/eval/ (every results file
    /// there, merged).
    dataset: PathBuf,
    /// The HTML file [default: DATASET/eval/report.html].
    #[arg(long)]
    out: Option<PathBuf>,
    /// The method the paired differences are taken against.
    #[arg(long, default_value = DEFAULT_BASE)]
    base: String,
    /// The method whose predictions are shown [default: the first with a predictions
    /// folder, DATASET/eval/predictions/<method>/, or a `predictions:DIR` method].
    #[arg(long)]
    show: Option<String>,
    /// The template selection of the shown targets.
    #[arg(long, default_value = "random")]
    selection: String,
}

/// The method paired differences are taken against unless `--base` says otherwise.
pub const DEFAULT_BASE: &str = "identity";

/// Points per cloud in the 3D views (a stride subsample).
const VIEW_POINTS: usize = 1024;
/// Pixels of each grid tile.
const GRID_TILE: u32 = 192;
/// The viewer page, with `/*REPORT_DATA*/` and `<!--REPORT_BODY-->` to fill.
const PAGE: &str = include_str!("report.html");

/// Every results file (`*.jsonl`) in `eval_dir`, merged; a file that is a link out of
/// `eval_dir` is refused.
pub fn results_in(eval_dir: &Path) -> Result<Vec<PairResult>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(eval_dir)
        .with_context(|| format!("{}: no results", eval_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
        .collect();
    files.sort();
    for file in &files {
        godeform_core::paths::confine(eval_dir, file)?;
    }
    Ok(merge_results(&files)?)
}

/// A target shown in the grid and the 3D views, with what is drawn of it.
pub struct Shown {
    category: String,
    target: String,
    template: String,
    image: Image<[u8; 3]>,
    camera: Camera,
    template_points: Vec<Vec3>,
    deformed: Vec<Vec3>,
    truth: Vec<Vec3>,
    /// The template mesh moved through the prediction, when the template has one.
    mesh: Option<TriMesh>,
}

impl Shown {
    fn deformation(&self) -> Deformation<'_> {
        Deformation {
            template: &self.template_points,
            deformed: &self.deformed,
            camera: &self.camera,
            image: Some(&self.image),
            truth: Some(&self.truth),
            overlay: false,
            mesh: self.mesh.as_ref(),
        }
    }
}

/// Per category the first test target of `name` under `selection`, read with its
/// template, ground truth and the prediction `dir/<target>__<template>.ply`.
pub fn shown_targets(
    root: &Path,
    manifest: &Manifest,
    results: &[PairResult],
    name: &str,
    dir: &Path,
    selection: Selection,
) -> Result<Vec<Shown>> {
    let mut shown = Vec::new();
    let mut done = std::collections::HashSet::new();
    let points = |p: PathBuf| -> Result<Vec<Vec3>> { Ok(read_ply(&p)?.vertices.positions) };
    for r in results
        .iter()
        .filter(|r| r.method == name && r.selection == selection)
    {
        if !done.insert(r.category.clone()) {
            continue;
        }
        let shape = |id: &str| {
            manifest
                .shapes
                .iter()
                .find(|e| e.id == id && e.category == r.category)
                .with_context(|| format!("{id}: not in the manifest"))
                .and_then(|e| Ok(shape_dir(root, e)?))
        };
        let (target, template) = (shape(&r.target)?, shape(&r.template)?);
        let camera = read_camera(target.join("views/00/camera.json"))?;
        let template_points = points(template.join("points.ply"))?;
        let deformed = points(dir.join(format!("{}__{}.ply", r.target, r.template)))?;
        let surface = template.join("mesh.ply");
        let mesh = if surface.exists() {
            let bound = BoundMesh::bind(
                &read_ply(&surface)?,
                &template_points,
                MeshDeformOptions::default(),
            )
            .with_context(|| surface.display().to_string())?;
            Some(deformed_surface(&bound, &template_points, &deformed)?)
        } else {
            None
        };
        shown.push(Shown {
            category: r.category.clone(),
            target: r.target.clone(),
            template: r.template.clone(),
            image: resized(
                &read_rgb(target.join("views/00/rgb.png"))?,
                GRID_TILE,
                GRID_TILE,
            ),
            camera: Camera {
                intrinsics: camera.intrinsics.resized(GRID_TILE, GRID_TILE),
                ..camera
            },
            template_points,
            deformed,
            truth: points(target.join("points.ply"))?,
            mesh,
        });
    }
    Ok(shown)
}

/// The qualitative grid: a row per shown target (target image, template, prediction,
/// ground truth), the first row labelled.
pub fn grid(shown: &[Shown]) -> Result<Image<[u8; 3]>> {
    let mut rows = Vec::new();
    for s in shown {
        let tiles = tiles(&s.deformation())?;
        rows.push(if rows.is_empty() {
            side_by_side(&labelled(&tiles))
        } else {
            side_by_side(&tiles.into_iter().map(|(_, t)| t).collect::<Vec<_>>())
        });
    }
    stacked(&rows)
}

/// `text` with HTML's special characters escaped.
fn html(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

fn selection_name(s: Selection) -> String {
    format!("{s:?}").to_lowercase()
}

/// The methods of `results` in first-seen order.
fn methods(results: &[PairResult]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in results {
        if !out.contains(&r.method) {
            out.push(r.method.clone());
        }
    }
    out
}

/// The (seen, selection) columns that hold results, seen first.
fn columns(results: &[PairResult]) -> Vec<(bool, Selection)> {
    let mut out = Vec::new();
    for seen in [true, false] {
        for s in [Selection::Random, Selection::Retrieved, Selection::Oracle] {
            if results.iter().any(|r| r.seen == seen && r.selection == s) {
                out.push((seen, s));
            }
        }
    }
    out
}

fn column_name((seen, s): (bool, Selection)) -> String {
    format!(
        "{} {}",
        if seen { "seen" } else { "unseen" },
        selection_name(s)
    )
}

/// Table 1: a row per method, a cell per column: CD x1e3 (the moved mesh's, when every
/// pair has one) / EMD x1e2 / S-IoU %.
fn table(results: &[PairResult]) -> String {
    let cols = columns(results);
    let mut out = String::from("<table><tr><th>method</th>");
    for &c in &cols {
        let _ = write!(out, "<th>{}</th>", column_name(c));
    }
    out.push_str("</tr>");
    for m in methods(results) {
        let _ = write!(out, "<tr><td>{}</td>", html(&m));
        for &(seen, s) in &cols {
            let c = cell(results, &m, seen, s);
            if c.pairs == 0 {
                out.push_str("<td>-</td>");
            } else {
                let mesh = match c.mesh_cd {
                    Some(m) => format!(" ({:.2})", m * 1e3),
                    None => String::new(),
                };
                let _ = write!(
                    out,
                    "<td>{:.2}{mesh} / {:.2} / {:.1} <small>({})</small></td>",
                    c.cd * 1e3,
                    c.emd * 1e2,
                    c.siou * 100.0,
                    c.pairs
                );
            }
        }
        out.push_str("</tr>");
    }
    out.push_str("</table>");
    out
}

/// The paired differences of every method against `base`, per column.
fn paired_table(results: &[PairResult], base: &str) -> String {
    let mut out = String::from(
        "<table><tr><th>method</th><th>column</th><th>pairs</th>\
         <th>dCD x1e3</th><th>dEMD x1e2</th><th>better CD</th></tr>",
    );
    let mut any = false;
    for m in methods(results).iter().filter(|m| *m != base) {
        for (seen, s) in columns(results) {
            let Some(p) = paired(results, m, base, seen, s) else {
                continue;
            };
            any = true;
            let _ = write!(
                out,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{:+.2} &plusmn; {:.2}</td>\
                 <td>{:+.2} &plusmn; {:.2}</td><td>{:.0}%</td></tr>",
                html(m),
                column_name((seen, s)),
                p.pairs,
                p.cd.mean * 1e3,
                p.cd.se * 1e3,
                p.emd.mean * 1e2,
                p.emd.se * 1e2,
                p.better_cd * 100.0
            );
        }
    }
    out.push_str("</table>");
    if any {
        out
    } else {
        format!(
            "<p>No pairs shared with {} (at least two per column).</p>",
            html(base)
        )
    }
}

/// Colours of the methods' bars, in order.
const PALETTE: [&str; 6] = [
    "#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#b07aa1",
];

/// Per-category bars of mean CD x1e3 under `selection`, a bar per method (SVG).
fn bars(results: &[PairResult], selection: Selection) -> String {
    let methods = methods(results);
    let mut categories: Vec<&str> = results
        .iter()
        .filter(|r| r.selection == selection)
        .map(|r| r.category.as_str())
        .collect();
    categories.sort_unstable();
    categories.dedup();
    let mean = |m: &str, c: &str| {
        let v: Vec<f64> = results
            .iter()
            .filter(|r| r.method == m && r.category == c && r.selection == selection)
            .map(|r| r.cd * 1e3)
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let top = categories
        .iter()
        .flat_map(|c| methods.iter().filter_map(|m| mean(m, c)))
        .fold(0.0f64, f64::max)
        .max(1e-12);
    let (bar, gap, label, width) = (10.0, 8.0, 110.0, 420.0);
    let group = bar * methods.len() as f64 + gap;
    let height = group * categories.len() as f64 + 20.0 * methods.len() as f64 + 10.0;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"{height}\" \
         font-size=\"11\" font-family=\"sans-serif\">",
        label + width + 60.0
    );
    for (ci, c) in categories.iter().enumerate() {
        let y0 = ci as f64 * group;
        let _ = write!(
            svg,
            "<text x=\"0\" y=\"{}\">{}</text>",
            y0 + group / 2.0,
            html(c)
        );
        for (mi, m) in methods.iter().enumerate() {
            if let Some(v) = mean(m, c) {
                let y = y0 + mi as f64 * bar;
                let w = width * v / top;
                let _ = write!(
                    svg,
                    "<rect x=\"{label}\" y=\"{y}\" width=\"{w:.1}\" height=\"{}\" fill=\"{}\">\
                     <title>{}: {v:.2}</title></rect><text x=\"{:.1}\" y=\"{}\">{v:.2}</text>",
                    bar - 1.0,
                    PALETTE[mi % PALETTE.len()],
                    html(m),
                    label + w + 3.0,
                    y + bar - 1.5
                );
            }
        }
    }
    for (mi, m) in methods.iter().enumerate() {
        let y = group * categories.len() as f64 + 14.0 + 20.0 * mi as f64;
        let _ = write!(
            svg,
            "<rect x=\"{label}\" y=\"{}\" width=\"12\" height=\"12\" fill=\"{}\"/>\
             <text x=\"{}\" y=\"{y}\">{}</text>",
            y - 10.0,
            PALETTE[mi % PALETTE.len()],
            label + 18.0,
            html(m)
        );
    }
    svg.push_str("</svg>");
    svg
}

/// A stride subsample of at most [`VIEW_POINTS`] indices of `n` points.
fn subsample(n: usize) -> Vec<usize> {
    let step = n.div_ceil(VIEW_POINTS).max(1);
    (0..n).step_by(step).collect()
}

/// The 3D views' data: per shown target its clouds (flat xyz rounded to 1e-4, centred on
/// the template's box and scaled by its half diagonal) and colours (flat rgb).
fn view_data(shown: &[Shown]) -> Result<serde_json::Value> {
    let mut targets = Vec::new();
    for s in shown {
        let b = Aabb::of(&s.template_points).context("template points")?;
        let (centre, scale) = (
            0.5 * (b.min + b.max),
            2.0 / (b.max - b.min).length().max(1e-9),
        );
        let flat = |points: &[Vec3], idx: &[usize]| -> Vec<f64> {
            idx.iter()
                .flat_map(|&i| {
                    let p = (points[i] - centre) * scale;
                    [p.x, p.y, p.z].map(|v| (v as f64 * 1e4).round() / 1e4)
                })
                .collect()
        };
        let colors = correspondence_colors(&s.template_points)?;
        let idx = subsample(s.template_points.len().min(s.deformed.len()));
        let rgb: Vec<u8> = idx.iter().flat_map(|&i| colors[i]).collect();
        let truth_idx = subsample(s.truth.len());
        targets.push(json!({
            "category": s.category, "target": s.target, "template": s.template,
            "clouds": [
                {"name": "template", "points": flat(&s.template_points, &idx), "colors": rgb},
                {"name": "prediction", "points": flat(&s.deformed, &idx), "colors": rgb},
                {"name": "ground truth", "points": flat(&s.truth, &truth_idx), "colors": [150, 150, 150]},
            ],
        }));
    }
    Ok(json!({ "targets": targets }))
}

/// Writes the report of `results` (over the dataset at `root`) to `path`; with `shown`
/// (a method's name and its predictions folder), also the grid and the 3D views of its
/// targets under `selection`.
pub fn write(
    path: &Path,
    root: &Path,
    manifest: &Manifest,
    results: &[PairResult],
    base: &str,
    shown: Option<(&str, &Path)>,
    selection: Selection,
) -> Result<()> {
    if results.is_empty() {
        bail!("no results to report (run `godeform eval` first)");
    }
    let mut body = format!(
        "<h1>godeform results: {}</h1><p>{} pairs scored; {} shapes in the dataset, \
         {} appearance, seed {}. CD in units of 1e-3, EMD of 1e-2 (canonical frame, \
         the object's box diagonal is 1), S-IoU in %.</p>",
        html(&root.display().to_string()),
        results.len(),
        manifest.shapes.len(),
        html(&format!("{:?}", manifest.config.appearance).to_lowercase()),
        manifest.config.seed,
    );
    let _ = write!(
        body,
        "<h2>Table 1</h2><p>CD / EMD / S-IoU (pairs), means over the column's pairs.</p>{}",
        table(results)
    );
    let _ = write!(
        body,
        "<h2>Paired differences against {}</h2><p>Method minus {} on the same \
         (target, template) pairs: mean &plusmn; standard error; negative is better.</p>{}",
        html(base),
        html(base),
        paired_table(results, base)
    );
    for s in [Selection::Random, Selection::Retrieved, Selection::Oracle] {
        if results.iter().any(|r| r.selection == s) {
            let _ = write!(
                body,
                "<h2>CD x1e3 per category, {} templates</h2>{}",
                selection_name(s),
                bars(results, s)
            );
        }
    }
    let mut data = json!({"targets": []});
    if let Some((name, dir)) = shown {
        let targets = shown_targets(root, manifest, results, name, dir, selection)?;
        if !targets.is_empty() {
            let png = encode_rgb(&grid(&targets)?)?;
            let _ = write!(
                body,
                "<h2>Qualitative results of {}, {} templates</h2><p>Per category its first \
                 test target: image, template, prediction, ground truth. Colours: a \
                 point's place on the template (red grows with x, green with y, blue with \
                 z); the same colour on template and prediction is the same point.</p>\
                 <img alt=\"qualitative grid\" src=\"data:image/png;base64,{}\">\
                 <h2>3D views</h2><p>Drag to orbit, wheel to zoom; the three clouds turn \
                 together.</p><div id=\"views\"></div>",
                html(name),
                selection_name(selection),
                base64::engine::general_purpose::STANDARD.encode(png)
            );
            data = view_data(&targets)?;
        }
    }
    // `<` escaped so that no string in the data can close the script element.
    let data = serde_json::to_string(&data)?.replace('<', "\\u003c");
    let page = PAGE
        .replace("<!--REPORT_BODY-->", &body)
        .replace("/*REPORT_DATA*/", &data);
    godeform_core::io::write_atomically(path, page.as_bytes())?;
    Ok(())
}

/// The predictions folder of method `name` under `eval_dir`, when it has one.
pub fn predictions_dir(eval_dir: &Path, name: &str) -> Option<PathBuf> {
    match name.strip_prefix("predictions:") {
        Some(dir) => Some(PathBuf::from(dir)),
        None => Some(eval_dir.join("predictions").join(name)).filter(|d| d.is_dir()),
    }
}

pub fn run(args: &Args) -> Result<()> {
    let manifest = read_manifest(&args.dataset)?;
    let eval_dir = args.dataset.join("eval");
    // What the report reads and writes inside the dataset stays inside it.
    godeform_core::paths::confine(&args.dataset, &eval_dir)?;
    let results = results_in(&eval_dir)?;
    let selection = crate::eval::parse_selection(&args.selection)?;
    let shown = match &args.show {
        Some(name) => {
            if !results.iter().any(|r| &r.method == name) {
                bail!(
                    "--show {name:?}: no results of that method in {}",
                    eval_dir.display()
                );
            }
            let dir = predictions_dir(&eval_dir, name)
                .with_context(|| format!("--show {name:?}: no predictions folder"))?;
            Some((name.clone(), dir))
        }
        None => methods(&results)
            .into_iter()
            .find_map(|m| Some((m.clone(), predictions_dir(&eval_dir, &m)?))),
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| eval_dir.join("report.html"));
    godeform_core::paths::confine_if_inside(&args.dataset, &out)?;
    write(
        &out,
        &args.dataset,
        &manifest,
        &results,
        &args.base,
        shown.as_ref().map(|(n, d)| (n.as_str(), d.as_path())),
        selection,
    )?;
    note!("report: {}", out.display());
    Ok(())
}
