//! Model configs: the presets parse, and an ablated network is refused rather than run as
//! the full one.

use std::path::Path;

use godeform_model::config::ModelConfig;

fn preset(name: &str) -> serde_json::Value {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../assets/configs/{name}.json"));
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn every_ablation_switch_off_is_refused_naming_the_file() {
    let base = preset("tiny");
    assert!(ModelConfig::from_json(&base.to_string(), "tiny.json").is_ok());
    for switch in [
        "view_aggregation",
        "multi_view_template",
        "primary_view_selection",
        "primary_view_query",
        "pose_embedding",
        "pose_aware_fusion",
        "propagation",
        "relational_alignment",
    ] {
        let mut json = base.clone();
        json["ablation"] = serde_json::json!({ switch: false });
        let err = ModelConfig::from_json(&json.to_string(), "run/model.json")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("run/model.json")
                && err.contains("ablation")
                && err.contains("full network"),
            "{switch}: {err}"
        );
        json["ablation"] = serde_json::json!({ switch: true });
        assert!(
            ModelConfig::from_json(&json.to_string(), "run/model.json").is_ok(),
            "{switch}"
        );
    }
}
