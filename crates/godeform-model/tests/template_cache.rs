//! The prepared template keeps its points' geometric features (step 6, which does not
//! depend on the image): `condition` gives the same condition from them as from
//! computing them, and the template cache keeps them (a cache written before they were
//! kept gets them when it is read). A template of other sizes than the network's is
//! refused by `condition` with the array it concerns.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use godeform_gpu::Cpu;
use godeform_model::{GoDeform, ModelConfig, PreparedTemplate, Template, Weights};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tiny() -> GoDeform {
    let path = root().join("assets/configs/tiny.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let config = ModelConfig::from_json(&text, &path.display().to_string()).unwrap();
    GoDeform::synthetic(config, 5, Arc::new(Cpu)).unwrap()
}

/// The condition of `template` for a random target (tokens and global token).
fn condition(model: &GoDeform, template: &PreparedTemplate) -> godeform_model::Result<Vec<f32>> {
    let b = model.backend();
    let s = model.config.encoder.image_size;
    let mut rng = godeform_core::rng::Rng::new(3);
    let pixels: Vec<f32> = (0..3 * s * s).map(|_| rng.normal() as f32).collect();
    let target = model.encoder.forward(&b.upload(&pixels, &[1, 3, s, s])?)?;
    let global = b.download(&target.global)?;
    let c = model.condition(&[template], &target.patches, &global)?;
    Ok(b.download(&c)?)
}

#[test]
fn kept_geometric_features_give_the_condition_of_computed_ones_and_survive_the_cache() {
    let model = tiny();
    let c = &model.config;
    let template = Template::read(
        &root().join("assets/templates/mug/mug_0000"),
        c.template.num_points,
    )
    .unwrap();
    let prepared = model.prepare(&template).unwrap();
    let kept = prepared
        .geometry
        .clone()
        .expect("prepare keeps the geometry");
    assert_eq!(kept.len(), c.template.num_points * c.geometry.out_dim);
    assert!(kept.iter().all(|v| v.is_finite()) && kept.iter().any(|&v| v != 0.0));

    // The same condition, bit for bit, from the kept features and from none.
    let with = condition(&model, &prepared).unwrap();
    let without = condition(
        &model,
        &PreparedTemplate {
            geometry: None,
            ..prepared.clone()
        },
    )
    .unwrap();
    assert!(
        with.iter()
            .zip(&without)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );

    // Arrays of the wrong size, or indices past the points, are refused, not read past.
    let broken = [
        (
            PreparedTemplate {
                geometry: Some(kept[1..].to_vec()),
                ..prepared.clone()
            },
            "geometry holds",
        ),
        (
            PreparedTemplate {
                visible_features: prepared.visible_features[..c.encoder.hidden_size].to_vec(),
                ..prepared.clone()
            },
            "visible_features holds",
        ),
        (
            PreparedTemplate {
                world_from_camera: prepared.world_from_camera[..1].to_vec(),
                ..prepared.clone()
            },
            "world_from_camera holds",
        ),
        (
            PreparedTemplate {
                visible_index: vec![c.template.num_points as u32; prepared.visible_index.len()],
                ..prepared.clone()
            },
            "not a point below",
        ),
    ];
    for (t, want) in broken {
        let err = condition(&model, &t).unwrap_err().to_string();
        assert!(err.contains("template 0") && err.contains(want), "{err}");
    }

    // The cache keeps them; a cache without them gets them when it is read.
    let dir = std::env::temp_dir().join(format!("godeform-template-cache-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, geometry) in [("kept", prepared.geometry.clone()), ("old", None)] {
        let t = PreparedTemplate {
            geometry,
            ..prepared.clone()
        };
        let bytes = t.to_safetensors(&model.digest, &c.name).unwrap();
        let mut w = Weights::parse(&bytes, name.to_owned()).unwrap();
        let (read, _) = PreparedTemplate::from_weights_file(
            &mut w,
            c.template.num_views,
            c.template.num_visible,
            c.encoder.hidden_size,
            c.geometry.out_dim,
        )
        .unwrap();
        assert_eq!(read.geometry, t.geometry, "{name}");
        let path = dir.join(format!("{name}.template.safetensors"));
        std::fs::write(&path, &bytes).unwrap();
        let loaded = model.load_prepared(&path).unwrap();
        assert_eq!(loaded.geometry.as_ref(), Some(&kept), "{name}");
        // A cache whose features have another width is refused.
        let mut w = Weights::parse(&bytes, name.to_owned()).unwrap();
        let wider = PreparedTemplate::from_weights_file(
            &mut w,
            c.template.num_views,
            c.template.num_visible,
            c.encoder.hidden_size,
            c.geometry.out_dim + 1,
        );
        assert_eq!(wider.is_err(), t.geometry.is_some(), "{name}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The tiny network with a part-label vocabulary (step 7b).
fn labelled(labels: &[&str]) -> GoDeform {
    let path = root().join("assets/configs/tiny.json");
    let mut config =
        ModelConfig::from_json(&std::fs::read_to_string(&path).unwrap(), "tiny").unwrap();
    config.part_labels = labels.iter().map(|s| s.to_string()).collect();
    GoDeform::synthetic(config, 5, Arc::new(Cpu)).unwrap()
}

#[test]
fn part_labels_reach_the_prepared_template_its_cache_and_the_condition() {
    let dir = root().join("assets/templates/mug/mug_0000");
    // The vocabulary leaves "inside" out: its points are unknown (row 0).
    let model = labelled(&["handle", "outside"]);
    let c = &model.config;
    let template = Template::read(&dir, c.template.num_points).unwrap();
    let names = template
        .part_names
        .clone()
        .expect("a shape folder with parts.json");
    let all: Vec<String> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("parts.json")).unwrap()).unwrap();
    assert!(names.iter().all(|n| all.contains(n)));
    let prepared = model.prepare(&template).unwrap();
    let rows = prepared
        .parts
        .clone()
        .expect("a labelled network keeps the rows");
    for (name, row) in names.iter().zip(&rows) {
        let want = match name.as_str() {
            "handle" => 1,
            "outside" => 2,
            _ => 0,
        };
        assert_eq!(*row, want, "{name}");
    }
    assert!(rows.contains(&0) && rows.contains(&1) && rows.contains(&2));

    // The labels change the condition; None is every point unknown.
    let with = condition(&model, &prepared).unwrap();
    let none = PreparedTemplate {
        parts: None,
        ..prepared.clone()
    };
    let unknown = PreparedTemplate {
        parts: Some(vec![0; rows.len()]),
        ..prepared.clone()
    };
    let without = condition(&model, &none).unwrap();
    assert_eq!(without, condition(&model, &unknown).unwrap());
    assert!(with.iter().zip(&without).any(|(a, b)| (a - b).abs() > 1e-4));

    // The cache keeps the rows; rows past the vocabulary or of the wrong count are refused.
    let bytes = prepared.to_safetensors(&model.digest, &c.name).unwrap();
    let mut w = Weights::parse(&bytes, "labelled".to_owned()).unwrap();
    let (read, _) = PreparedTemplate::from_weights_file(
        &mut w,
        c.template.num_views,
        c.template.num_visible,
        c.encoder.hidden_size,
        c.geometry.out_dim,
    )
    .unwrap();
    assert_eq!(read, prepared);
    for (parts, want) in [
        (vec![3; rows.len()], "parts holds row 3"),
        (vec![0; rows.len() - 1], "parts holds"),
    ] {
        let t = PreparedTemplate {
            parts: Some(parts),
            ..prepared.clone()
        };
        let err = condition(&model, &t).unwrap_err().to_string();
        assert!(err.contains(want), "{err}");
    }

    // A network without part labels keeps none, so its caches are as before.
    assert_eq!(tiny().prepare(&template).unwrap().parts, None);
    // A point template has no labels.
    let points =
        Template::from_points(template.points.clone(), None, c.template.num_points).unwrap();
    assert!(points.part_names.is_none());
}

#[test]
fn a_folder_of_one_part_name_is_unlabelled_and_bad_part_files_are_named() {
    let src = root().join("assets/templates/mug/mug_0000");
    let tmp = std::env::temp_dir().join(format!("godeform-parts-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    for f in ["mesh.ply", "points.ply", "face_parts.npy"] {
        std::fs::copy(src.join(f), tmp.join(f)).unwrap();
    }
    let model = labelled(&["handle", "outside"]);
    let n = model.config.template.num_points;
    // Every point named "mesh": no labels.
    std::fs::write(tmp.join("parts.json"), r#"["mesh","mesh","mesh"]"#).unwrap();
    assert!(Template::read(&tmp, n).unwrap().part_names.is_none());
    // Too few names for the labels, or not a list of names: an error naming the file.
    for text in [r#"["a"]"#, r#"{"a": 1}"#] {
        std::fs::write(tmp.join("parts.json"), text).unwrap();
        let err = Template::read(&tmp, n).unwrap_err().to_string();
        assert!(
            err.contains("parts.json") || err.contains("points.ply"),
            "{err}"
        );
    }
    std::fs::remove_dir_all(&tmp).unwrap();
}

#[test]
fn templates_without_a_shape_or_outside_the_canonical_frame_are_refused() {
    let n = 1024;
    let chair = Template::read(&root().join("assets/templates/chair/chair_0000"), n).unwrap();
    let scaled = |k: f32| chair.points.iter().map(|p| *p * k).collect::<Vec<_>>();
    for (points, want) in [
        (
            vec![godeform_core::Vec3::splat(0.2); n],
            "all its points coincide",
        ),
        (scaled(1000.0), "bounding-box diagonal is 1000"),
        (scaled(0.15), "bounding-box diagonal is 0.15"),
    ] {
        let err = Template::from_points(points, None, n)
            .unwrap_err()
            .to_string();
        assert!(err.contains(want), "{err}");
    }
    let mut bad = chair.points.clone();
    bad[7].y = f32::NAN;
    let err = Template::from_points(bad, None, n).unwrap_err().to_string();
    assert!(err.contains("point 7 is not finite"), "{err}");
    // The canonical frame's own templates, and modest rescalings, are kept.
    for k in [0.6, 1.0, 1.9] {
        Template::from_points(scaled(k), None, n).unwrap();
    }
}
