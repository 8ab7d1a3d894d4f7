use godeform_core::data::dataset::{DatasetConfig, Role, generate_dataset, shape_dir};
use godeform_core::data::eval::{EvalOptions, Method, Selection, cell, evaluate, planned_pairs};
use godeform_core::fit::FitOptions;

#[test]
fn identity_and_perfect_predictions_score_as_they_must_and_runs_resume() {
    let root = std::env::temp_dir().join(format!("godeform-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let config = DatasetConfig {
        shapes_per_category: 13,
        templates: 3,
        resolution: 32,
        points: 128,
        dense_points: 64,
        views: 2,
        ..DatasetConfig::default()
    };
    let m = generate_dataset(&root, &config, |_, _, _| {}).unwrap();
    // "Perfect" predictions: each target's own points, saved under the pair's name.
    let perfect = root.join("perfect");
    std::fs::create_dir_all(&perfect).unwrap();
    for p in &m.random_pairs {
        let target = m.shapes.iter().find(|e| e.id == p.target).unwrap();
        std::fs::copy(
            shape_dir(&root, target).unwrap().join("points.ply"),
            perfect.join(format!("{}__{}.ply", p.target, p.template)),
        )
        .unwrap();
    }
    let options = EvalOptions {
        methods: vec![
            Method::Identity,
            Method::Predictions {
                name: "perfect".into(),
                dir: perfect.clone(),
            },
        ],
        selections: vec![Selection::Random, Selection::Oracle],
        splat_radius: 0.02,
        ..EvalOptions::default()
    };
    let results = root.join("eval/results.jsonl");
    let (all, skipped) = evaluate(&root, &m, &options, &results, |_, _| {}).unwrap();
    let tests = m.shapes.iter().filter(|e| e.role == Role::Test).count();
    assert_eq!(all.len() + skipped.len(), 4 * tests);
    // Perfect predictions exist for the random pairs only: the oracle's are skipped
    // unless the oracle happens to pick the same template.
    assert!(
        skipped
            .iter()
            .all(|s| s.what.contains("perfect") && s.what.contains("Oracle")),
        "{skipped:?}"
    );
    for r in all.iter().filter(|r| r.method == "perfect") {
        assert!(r.cd == 0.0 && r.emd == 0.0 && r.siou == 1.0, "{r:?}");
    }
    // The oracle's template is never worse in CD than the random one.
    for r in all
        .iter()
        .filter(|r| r.method == "identity" && r.selection == Selection::Random)
    {
        let o = all
            .iter()
            .find(|o| {
                o.method == "identity" && o.selection == Selection::Oracle && o.target == r.target
            })
            .unwrap();
        assert!(
            o.cd <= r.cd + 1e-12,
            "{} oracle {} > random {}",
            r.target,
            o.cd,
            r.cd
        );
    }
    // Generated shapes carry part labels: every pair has a part accuracy, and the
    // undeformed template of the same category already transfers most labels.
    assert!(
        all.iter()
            .all(|r| r.part_accuracy.is_some_and(|a| (0.0..=1.0).contains(&a)))
    );
    let oracle = cell(&all, "identity", false, Selection::Oracle);
    assert!(oracle.part_accuracy.unwrap() > 0.5, "{oracle:?}");
    // Every template has a mesh: every pair has a mesh CD, and the identity's is that of
    // the template's own (split) surface, sampled as the truth is.
    assert!(all.iter().all(|r| r.mesh_cd.is_some()));
    for r in all.iter().filter(|r| r.method == "identity").take(6) {
        use godeform_core::geometry::chamfer::{ChamferOptions, chamfer};
        use godeform_core::geometry::mesh_deform::{BoundMesh, MeshDeformOptions};
        use godeform_core::io::ply::read_ply;
        let shape =
            |id: &str| shape_dir(&root, m.shapes.iter().find(|e| e.id == id).unwrap()).unwrap();
        let template = shape(&r.template);
        let points = read_ply(template.join("points.ply"))
            .unwrap()
            .vertices
            .positions;
        let truth = read_ply(shape(&r.target).join("points.ply"))
            .unwrap()
            .vertices
            .positions;
        let mesh = read_ply(template.join("mesh.ply")).unwrap();
        let bound = BoundMesh::bind(&mesh, &points, MeshDeformOptions::default()).unwrap();
        let samples =
            godeform_core::geometry::sampling::sample_surface(bound.mesh(), truth.len(), 0)
                .unwrap()
                .positions;
        let want = chamfer(&samples, &truth, ChamferOptions::default())
            .unwrap()
            .distance;
        let got = r.mesh_cd.unwrap();
        assert!(
            (got - want).abs() <= 1e-3 * want,
            "{}: mesh CD {got}, want {want}",
            r.target
        );
    }
    let seen = cell(&all, "identity", true, Selection::Random);
    assert_eq!(
        seen.pairs,
        m.shapes
            .iter()
            .filter(|e| e.role == Role::Test && e.seen)
            .count()
    );
    assert!(
        seen.cd > 0.0 && seen.siou > 0.0 && seen.siou < 1.0,
        "{seen:?}"
    );

    // A rerun scores nothing new; a line cut short by an interruption is redone.
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let count = |_: usize, _: usize| {
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    };
    let (again, _) = evaluate(&root, &m, &options, &results, count).unwrap();
    assert_eq!(again.len(), all.len());
    let skipped_count = skipped.len();
    assert_eq!(
        calls.swap(0, std::sync::atomic::Ordering::Relaxed),
        skipped_count,
        "only the skipped pairs are tried again"
    );
    let text = std::fs::read_to_string(&results).unwrap();
    std::fs::write(&results, &text[..text.len() - 20]).unwrap();
    let (again, _) = evaluate(&root, &m, &options, &results, |_, _| {}).unwrap();
    assert_eq!(again.len(), all.len());

    // Three shards cover the targets once; their merged results equal the whole run.
    let identity = EvalOptions {
        methods: vec![Method::Identity],
        ..options.clone()
    };
    let files: Vec<_> = (0..3)
        .map(|k| root.join(format!("eval/shard{k}.jsonl")))
        .collect();
    for (k, f) in files.iter().enumerate() {
        evaluate(
            &root,
            &m,
            &EvalOptions {
                shard: Some((k, 3)),
                ..identity.clone()
            },
            f,
            |_, _| {},
        )
        .unwrap();
    }
    let key = |r: &godeform_core::data::eval::PairResult| {
        (
            r.selection == Selection::Oracle,
            r.target.clone(),
            r.cd.to_bits(),
        )
    };
    let mut merged: Vec<_> = godeform_core::data::eval::merge_results(&files)
        .unwrap()
        .iter()
        .map(key)
        .collect();
    let mut whole: Vec<_> = all
        .iter()
        .filter(|r| r.method == "identity")
        .map(key)
        .collect();
    merged.sort();
    whole.sort();
    assert_eq!(merged, whole);
    assert!(
        evaluate(
            &root,
            &m,
            &EvalOptions {
                shard: Some((3, 3)),
                ..identity
            },
            &files[0],
            |_, _| {}
        )
        .is_err()
    );

    // The fit baseline on the unseen split only: better than identity on average.
    let fitting = EvalOptions {
        methods: vec![Method::Identity, Method::Fit(FitOptions::default())],
        selections: vec![Selection::Random],
        seen: Some(false),
        limit: Some(3),
        ..options.clone()
    };
    let (fitted, skipped) =
        evaluate(&root, &m, &fitting, &root.join("eval/fit.jsonl"), |_, _| {}).unwrap();
    assert!(skipped.is_empty(), "{skipped:?}");
    assert!(fitted.iter().all(|r| !r.seen));
    let (id, fit) = (
        cell(&fitted, "identity", false, Selection::Random),
        cell(&fitted, "fit", false, Selection::Random),
    );
    assert_eq!((id.pairs, fit.pairs), (12, 12));
    assert!(fit.cd < id.cd, "fit {fit:?} identity {id:?}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// Part-label accuracy against a brute-force nearest-neighbour count on random clouds
/// with random labels (ties to the lower index, like the k-NN).
#[test]
fn part_accuracy_matches_brute_force() {
    use godeform_core::data::eval::part_accuracy;
    use godeform_core::rng::Rng;
    let names = ["seat", "leg", "back"].map(String::from);
    for seed in 0..5 {
        let mut rng = Rng::new(seed);
        let predicted = crate::common::random_cloud(&mut rng, 300, 0.5, 0.0);
        let truth = crate::common::random_cloud(&mut rng, 200, 0.5, 0.0);
        let label = |rng: &mut Rng| names[rng.below(3) as usize].clone();
        let pp: Vec<String> = predicted.iter().map(|_| label(&mut rng)).collect();
        let tp: Vec<String> = truth.iter().map(|_| label(&mut rng)).collect();
        let hits = truth
            .iter()
            .zip(&tp)
            .filter(|(t, l)| {
                let best = (0..predicted.len())
                    .min_by(|&a, &b| {
                        let (da, db) = (
                            predicted[a].distance_squared(**t),
                            predicted[b].distance_squared(**t),
                        );
                        da.total_cmp(&db).then(a.cmp(&b))
                    })
                    .unwrap();
                pp[best] == **l
            })
            .count();
        let want = hits as f64 / truth.len() as f64;
        assert_eq!(part_accuracy(&predicted, &pp, &truth, &tp).unwrap(), want);
        // A shape against itself with its own labels: every label lands.
        assert_eq!(part_accuracy(&truth, &tp, &truth, &tp).unwrap(), 1.0);
    }
    assert!(part_accuracy(&[], &[], &[], &[]).is_err());
}

#[test]
fn retrieved_templates_come_from_the_caller_and_planned_pairs_match_scoring() {
    let root = std::env::temp_dir().join(format!("godeform-eval-ret-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let config = DatasetConfig {
        shapes_per_category: 12,
        templates: 2,
        resolution: 24,
        points: 64,
        dense_points: 32,
        views: 2,
        ..DatasetConfig::default()
    };
    let m = generate_dataset(&root, &config, |_, _, _| {}).unwrap();
    // "Retrieve" the last template of each category for every target but the first.
    let targets: Vec<_> = m.shapes.iter().filter(|e| e.role == Role::Test).collect();
    let retrieved: std::collections::HashMap<String, String> = targets[1..]
        .iter()
        .map(|t| {
            let last = m
                .shapes
                .iter()
                .rfind(|e| e.category == t.category && e.role == Role::Template)
                .unwrap();
            (t.id.clone(), last.id.clone())
        })
        .collect();
    let options = EvalOptions {
        selections: vec![Selection::Retrieved, Selection::Random, Selection::Oracle],
        retrieved: retrieved.clone(),
        ..EvalOptions::default()
    };
    let plan = planned_pairs(&root, &m, &options);
    assert_eq!(
        plan.len(),
        3 * targets.len() - 1,
        "the first has no retrieved template"
    );
    let (all, skipped) = evaluate(&root, &m, &options, &root.join("r.jsonl"), |_, _| {}).unwrap();
    assert_eq!(skipped.len(), 1);
    assert!(skipped[0].what.contains(&targets[0].id) && skipped[0].reason.contains("retrieved"));
    for (target, selection, template) in &plan {
        let r = all
            .iter()
            .find(|r| &r.target == target && r.selection == *selection)
            .unwrap();
        assert_eq!(&r.template, template, "{target} {selection:?}");
        if *selection == Selection::Retrieved {
            assert_eq!(template, &retrieved[target]);
        }
        if *selection == Selection::Random {
            let p = m.random_pairs.iter().find(|p| &p.target == target).unwrap();
            assert_eq!(template, &p.template);
        }
    }
    // Another network retrieves the first template for the second target: its stored
    // result is stale, so that pair (and only it) is scored again, with the new template.
    let moved = &targets[1];
    let first = m
        .shapes
        .iter()
        .find(|e| e.category == moved.category && e.role == Role::Template)
        .unwrap();
    assert_ne!(retrieved[&moved.id], first.id);
    let mut again = options.clone();
    again.selections = vec![Selection::Retrieved];
    again.retrieved.insert(moved.id.clone(), first.id.clone());
    let (rescored, _) = evaluate(&root, &m, &again, &root.join("r.jsonl"), |_, _| {}).unwrap();
    let rows: Vec<_> = rescored
        .iter()
        .filter(|r| r.target == moved.id && r.selection == Selection::Retrieved)
        .collect();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0].template, first.id);
    let retrieved_rows = all
        .iter()
        .filter(|r| r.selection == Selection::Retrieved)
        .count();
    assert_eq!(
        rescored.len(),
        retrieved_rows,
        "one stale result replaced by one new, and only the selection returned"
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn view_rankings_round_trip_and_bad_ones_are_named() {
    use godeform_core::data::eval::{read_view_ranking, write_view_ranking};
    let dir = std::env::temp_dir().join(format!("godeform-ranking-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("t__s.views.json");
    write_view_ranking(&path, &[2, 0, 3, 1]).unwrap();
    assert_eq!(read_view_ranking(&path).unwrap(), [2, 0, 3, 1]);
    for (text, words) in [
        (
            r#"{"view_ranking": [0, 0, 1]}"#,
            "each of the 3 views once, found 0",
        ),
        (
            r#"{"view_ranking": [0, 5]}"#,
            "each of the 2 views once, found 5",
        ),
        (r#"{"view_ranking": []}"#, "is empty"),
        (r#"{"view_ranking": [0], "x": 1}"#, "unknown field"),
        (r#"{"view_ranking": [-1]}"#, "view_ranking"),
        ("not json", "view ranking"),
    ] {
        std::fs::write(&path, text).unwrap();
        let err = read_view_ranking(&path).unwrap_err().to_string();
        assert!(
            err.contains(words) && err.contains("t__s.views.json"),
            "{text}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `paired` against a two-pass computation on random results: the mean and standard
/// error of the per-pair differences over exactly the (target, template) pairs both
/// methods scored in the column, written out with the textbook sum-of-squares formula.
#[test]
fn paired_differences_match_a_direct_computation_on_random_results() {
    use godeform_core::data::eval::{PairResult, paired};
    let mut rng = godeform_core::rng::Rng::new(11);
    for trial in 0..20 {
        let mut results = Vec::new();
        for i in 0..60 {
            for method in ["base", "m"] {
                // Some pairs only one method scored, some in the other split or selection.
                if rng.next_f64() < 0.15 {
                    continue;
                }
                results.push(PairResult {
                    method: method.into(),
                    selection: if i % 7 == 0 {
                        Selection::Oracle
                    } else {
                        Selection::Random
                    },
                    target: format!("t{}", i / 2),
                    template: format!("s{}", i % 2),
                    category: "c".into(),
                    seen: i % 5 != 0,
                    cd: rng.next_f64() * 1e-2,
                    mesh_cd: None,
                    emd: rng.next_f64() * 1e-1,
                    siou: rng.next_f64(),
                    part_accuracy: None,
                    part_ceiling: None,
                    pose: None,
                });
            }
        }
        let key = |r: &PairResult| (r.target.clone(), r.template.clone());
        let column = |r: &&PairResult| r.seen && r.selection == Selection::Random;
        let base: Vec<&PairResult> = results
            .iter()
            .filter(column)
            .filter(|r| r.method == "base")
            .collect();
        let mut cd = Vec::new();
        let mut emd = Vec::new();
        let mut better = 0;
        for r in results.iter().filter(column).filter(|r| r.method == "m") {
            if let Some(b) = base.iter().find(|b| key(b) == key(r)) {
                cd.push(r.cd - b.cd);
                emd.push(r.emd - b.emd);
                better += usize::from(r.cd < b.cd);
            }
        }
        let stats = |d: &[f64]| {
            let n = d.len() as f64;
            let (sum, squares) = (d.iter().sum::<f64>(), d.iter().map(|x| x * x).sum::<f64>());
            let var = (squares - sum * sum / n) / (n - 1.0);
            (sum / n, (var / n).sqrt())
        };
        let p = paired(&results, "m", "base", true, Selection::Random).unwrap();
        assert_eq!(p.pairs, cd.len(), "trial {trial}");
        let ((cd_mean, cd_se), (emd_mean, emd_se)) = (stats(&cd), stats(&emd));
        assert!((p.cd.mean - cd_mean).abs() < 1e-12 && (p.cd.se - cd_se).abs() < 1e-9);
        assert!((p.emd.mean - emd_mean).abs() < 1e-12 && (p.emd.se - emd_se).abs() < 1e-9);
        assert_eq!(p.better_cd, better as f64 / cd.len() as f64);
    }
    // Fewer than two shared pairs give no standard error, so no result.
    assert!(paired(&[], "m", "base", true, Selection::Random).is_none());
}

/// `evaluate` returns exactly the selection asked for, whatever else the results file
/// holds, and refuses an unknown category or a setting no pair can run with before
/// scoring anything.
#[test]
fn evaluation_returns_exactly_its_selection_and_checks_options_first() {
    let root = std::env::temp_dir().join(format!("godeform-eval-sel-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    // 10 targets per seen category: one of them a test target.
    let config = DatasetConfig {
        shapes_per_category: 12,
        templates: 2,
        resolution: 24,
        points: 64,
        dense_points: 64,
        views: 2,
        ..DatasetConfig::default()
    };
    let m = generate_dataset(&root, &config, |_, _, _| {}).unwrap();
    let results = root.join("eval/results.jsonl");
    let everything = EvalOptions::default();
    let (all, _) = evaluate(&root, &m, &everything, &results, |_, _| {}).unwrap();
    let chairs = EvalOptions {
        categories: vec!["chair".into()],
        limit: Some(1),
        ..EvalOptions::default()
    };
    let (some, skipped) = evaluate(&root, &m, &chairs, &results, |_, _| {}).unwrap();
    assert!(skipped.is_empty());
    let first_chair = m
        .shapes
        .iter()
        .find(|e| e.category == "chair" && e.role == Role::Test)
        .unwrap();
    assert!(all.len() > 1);
    assert_eq!(some.len(), 1, "{some:?}");
    assert_eq!(some[0].target, first_chair.id);
    let unseen = EvalOptions {
        seen: Some(false),
        ..EvalOptions::default()
    };
    let (unseen_rows, _) = evaluate(&root, &m, &unseen, &results, |_, _| {}).unwrap();
    assert!(!unseen_rows.is_empty() && unseen_rows.iter().all(|r| !r.seen));
    // Refused before scoring: nothing is appended to the results file.
    let before = std::fs::read(&results).unwrap();
    let bad = [
        EvalOptions {
            categories: vec!["nosuch".into()],
            ..EvalOptions::default()
        },
        EvalOptions {
            splat_radius: 0.0,
            ..EvalOptions::default()
        },
        EvalOptions {
            methods: vec![Method::Fit(FitOptions {
                neighbors: 0,
                ..FitOptions::default()
            })],
            ..EvalOptions::default()
        },
        EvalOptions {
            methods: vec![Method::Fit(FitOptions {
                arap_weight: f64::NAN,
                ..FitOptions::default()
            })],
            ..EvalOptions::default()
        },
    ];
    for (options, word) in bad
        .iter()
        .zip(["nosuch", "splat radius", "neighbors", "ARAP weight"])
    {
        let e = evaluate(&root, &m, options, &results, |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains(word), "{e}");
    }
    assert_eq!(std::fs::read(&results).unwrap(), before);
    std::fs::remove_dir_all(&root).unwrap();
}

/// A results file is untrusted: a score that cannot be one, or the same pair with the
/// same template scored twice with different numbers, is refused naming the file (and
/// the line); the same pair rescored with another template (a new retrieval) keeps the
/// last row.
#[test]
fn results_rows_with_impossible_or_conflicting_scores_are_refused() {
    use godeform_core::data::eval::{merge_results, read_results};
    let dir = std::env::temp_dir().join(format!("godeform-results-rows-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let row = |template: &str, cd: f64, siou: f64, part: Option<f64>| {
        let mut v = serde_json::json!({"method": "identity", "selection": "random", "target": "mug_0001",
            "template": template, "category": "mug", "seen": false, "cd": cd, "emd": 0.05, "siou": siou});
        if let Some(p) = part {
            v["part_accuracy"] = p.into();
        }
        v.to_string() + "\n"
    };
    let file = dir.join("results.jsonl");
    for (text, want) in [
        (row("mug_0000", -5.0, 0.5, None), "cd is -5"),
        (row("mug_0000", 0.01, 1.5, None), "siou is 1.5"),
        (
            row("mug_0000", 0.01, 0.5, Some(-0.1)),
            "part_accuracy is -0.1",
        ),
    ] {
        std::fs::write(&file, format!("{}{text}", row("mug_0002", 0.01, 0.5, None))).unwrap();
        let err = read_results(&file).unwrap_err().to_string();
        assert!(
            err.contains(want) && err.contains("line 2") && err.contains("results.jsonl"),
            "{err}"
        );
    }
    std::fs::write(
        &file,
        row("mug_0000", 0.01, 0.5, None) + &row("mug_0000", 0.02, 0.5, None),
    )
    .unwrap();
    let err = merge_results(std::slice::from_ref(&file))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("appears twice with different scores") && err.contains("results.jsonl"),
        "{err}"
    );
    // The same row twice is one pair; another template for the pair replaces it.
    std::fs::write(
        &file,
        row("mug_0000", 0.01, 0.5, None)
            + &row("mug_0000", 0.01, 0.5, None)
            + &row("mug_0003", 0.03, 0.4, None),
    )
    .unwrap();
    let merged = merge_results(std::slice::from_ref(&file)).unwrap();
    assert_eq!(merged.len(), 1);
    assert_eq!(
        (merged[0].template.as_str(), merged[0].cd),
        ("mug_0003", 0.03)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
