//! The image encoder against Hugging Face `transformers` on random tiny checkpoints
//! (fixtures/hf, written by fixtures/hf/make.py): patch and global tokens within 1e-4
//! of the reference's largest magnitude on the CPU, 1e-3 on wgpu.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use godeform_core::io::npy::{NpyData, read_npy};
use godeform_model::{Vit, VitConfig, Weights};

use godeform_gpu::backends_under_test;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/hf")
        .join(name)
}

fn array(path: &Path) -> (Vec<usize>, Vec<f32>) {
    let a = read_npy(path).unwrap();
    let NpyData::F32(v) = a.data else {
        panic!("{}: not float32", path.display())
    };
    (a.shape, v)
}

fn close(what: &str, got: &[f32], want: &[f32], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: sizes");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(f64::from(v.abs())));
    let worst = got
        .iter()
        .zip(want)
        .map(|(a, b)| f64::from((a - b).abs()))
        .fold(0.0, f64::max);
    assert!(
        worst <= tol * scale,
        "{what}: worst error {worst}, scale {scale}"
    );
}

fn check(name: &str) {
    let dir = fixture(name);
    let (shape, images) = array(&dir.join("images.npy"));
    let (hs, hidden) = array(&dir.join("last_hidden_state.npy"));
    let (_, pooled) = array(&dir.join("pooler_output.npy"));
    for backend in backends_under_test().expect("GODEFORM_REQUIRE_GPU=1 but no adapter") {
        let vit = Vit::from_pretrained(&dir, backend.clone()).unwrap();
        let out = vit
            .forward(&backend.upload(&images, &shape).unwrap())
            .unwrap();
        let (tokens, d) = (hs[1], hs[2]);
        let prefix = vit.config.prefix();
        let want: Vec<f32> = hidden
            .chunks_exact(tokens * d)
            .flat_map(|b| b[prefix * d..].to_vec())
            .collect();
        let tol = if backend.name().starts_with("CPU") {
            1e-4
        } else {
            1e-3
        };
        let what = format!("{name} on {}", backend.name());
        assert_eq!(
            out.grid,
            (shape[2] / vit.config.patch, shape[3] / vit.config.patch)
        );
        close(
            &format!("{what}: patch tokens"),
            &backend.download(&out.patches).unwrap(),
            &want,
            tol,
        );
        close(
            &format!("{what}: global token"),
            &backend.download(&out.global).unwrap(),
            &pooled,
            tol,
        );
    }
}

#[test]
fn dinov3_matches_transformers() {
    check("dinov3");
}

#[test]
fn dinov2_with_interpolated_positions_matches_transformers() {
    check("dinov2");
}

#[test]
fn a_config_that_does_not_fit_the_weights_names_the_key() {
    let dir = fixture("dinov3");
    let text = std::fs::read_to_string(dir.join("config.json")).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["intermediate_size"] = 80.into();
    let config = VitConfig::from_hf_json(&json.to_string(), "config.json").unwrap();
    let mut weights = Weights::read(&dir.join("model.safetensors")).unwrap();
    let err = Vit::load(config, &mut weights, Arc::new(godeform_gpu::Cpu))
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("layer.0.mlp.up_proj.weight has shape [96, 64], expected [80, 64]"),
        "{err}"
    );

    json["model_type"] = "vit".into();
    let err = VitConfig::from_hf_json(&json.to_string(), "c.json")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("c.json") && err.contains("model_type \"vit\""),
        "{err}"
    );
    let err = Weights::parse(b"not safetensors", "w.safetensors".into())
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.starts_with("w.safetensors: not a safetensors file"),
        "{err}"
    );
    // The weights file given where the checkpoint folder is expected.
    let file = dir.join("model.safetensors");
    let err = Vit::from_pretrained(&file, Arc::new(godeform_gpu::Cpu))
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("is a file") && err.contains("give its folder"),
        "{err}"
    );
}
