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
