//! The fuzzer's short run (CI's share of docs/RELIABILITY.md's long one), its regression
//! inputs, and the supervisor's own check on the canary target.

use std::path::{Path, PathBuf};
use std::process::Command;

use godeform_fuzz::{run_caught, targets};

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_godeform-fuzz")
}

fn scratch(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("godeform-fuzz-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn every_seed_is_accepted_by_its_reader() {
    // A seed the reader refuses would leave its mutations testing only the first check.
    use godeform_core::io::{ac3d, camera_json, gltf, grasp_json, image, npy, obj, off, ply, stl};
    for target in targets::all() {
        let seeds = (target.seeds)().unwrap();
        assert!(!seeds.is_empty(), "{}", target.name);
        for (i, seed) in seeds.iter().enumerate() {
            let text = std::str::from_utf8(seed).unwrap_or("");
            let accepted = match target.name {
                "ply" => ply::parse_ply(seed).is_ok(),
                "obj" => obj::parse_obj(seed).is_ok(),
                "npy" => npy::parse_npy(seed).is_ok(),
                // Every mesh seed has faces, so mutations reach the face parsers.
                "stl" => stl::parse_stl(seed).is_ok_and(|f| !f.mesh.faces.is_empty()),
                "off" => off::parse_off(seed).is_ok_and(|f| !f.mesh.faces.is_empty()),
                "ac3d" => ac3d::parse_ac3d(seed).is_ok_and(|f| !f.mesh.faces.is_empty()),
                "gltf" => gltf::parse_gltf(seed, None).is_ok_and(|f| !f.mesh.faces.is_empty()),
                "png" | "jpeg" | "webp-tiff-bmp" => image::decode_rgb(seed).is_ok(),
                "safetensors" => {
                    godeform_model::weights::Weights::parse(seed, "seed".into()).is_ok()
                }
                "config" => godeform_model::config::ModelConfig::from_json(text, "seed").is_ok(),
                "onnx" => godeform_model::onnx::parse(seed).is_ok_and(|g| {
                    godeform_model::salient::SalientNet::from_graph(
                        &g,
                        "seed",
                        std::sync::Arc::new(godeform_gpu::Cpu),
                    )
                    .is_ok()
                }),
                "mcap" => {
                    let mut read = godeform_core::io::mcap::read_bytes(seed, |_| true).unwrap();
                    let messages: Vec<_> = read.by_ref().collect();
                    assert_eq!(read.damage(), None);
                    messages.len() == 6
                        && messages.iter().all(|m| {
                            let schema = &m.channel.schema.as_ref().unwrap().name;
                            godeform_core::io::frames::decode(
                                schema,
                                &m.channel.message_encoding,
                                &m.data,
                            )
                            .is_ok()
                        })
                }
                "manifest" => godeform_core::data::dataset::parse_manifest(text).is_ok(),
                "camera" => camera_json::camera_from_json(text).is_ok(),
                "grasp" => grasp_json::grasp_from_json(text).is_ok(),
                "mjcf" => godeform_core::hand::parse_hand(text, Path::new("seed.xml")).is_ok(),
                other => panic!("a target this test does not know: {other}"),
            };
            assert!(
                accepted,
                "{} seed {i} is refused by its reader",
                target.name
            );
            assert_eq!(run_caught(&target, seed), None);
        }
    }
}

#[test]
fn a_short_run_of_every_target_finds_nothing() {
    let out = scratch("short");
    let run = Command::new(exe())
        .args(["run", "--seconds", "3", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let reports = summary["targets"].as_array().unwrap();
    assert_eq!(reports.len(), targets::all().len());
    for r in reports {
        assert!(r["inputs"].as_u64().unwrap() > 100, "{r}");
        assert!(r["peak_rss_mib"].as_f64().unwrap() < 1024.0, "{r}");
    }
    std::fs::remove_dir_all(&out).unwrap();
}

/// Every file under `regressions/<target>/` is an input a fuzz run once broke a reader
/// with; each must now be read (or refused) without a panic.
#[test]
fn saved_regressions_no_longer_break_their_readers() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions");
    let mut checked = 0;
    for target in targets::all() {
        let Ok(entries) = std::fs::read_dir(root.join(target.name)) else {
            continue;
        };
        for entry in entries {
            let path = entry.unwrap().path();
            let data = std::fs::read(&path).unwrap();
            assert_eq!(run_caught(&target, &data), None, "{}", path.display());
            checked += 1;
        }
    }
    assert!(
        checked > 0,
        "no regression inputs found under {}",
        root.display()
    );
}

#[test]
fn the_supervisor_records_panics_aborts_exhausted_memory_and_hangs() {
    let out = scratch("canary");
    let run = Command::new(exe())
        .args([
            "run",
            "canary",
            "--inputs",
            "300",
            "--seconds",
            "120",
            "--hang-seconds",
            "1",
        ])
        .args(["--memory-mib", "512", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(
        run.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("canary/report.json")).unwrap()).unwrap();
    assert_eq!(
        report["inputs"], 300,
        "every input is run once, the culprits included"
    );
    let findings = report["findings"].as_array().unwrap();
    let lengths = |kind: &str| -> Vec<usize> {
        findings
            .iter()
            .filter(|f| f["kind"] == kind)
            .map(|f| {
                let file = f["file"].as_str().unwrap();
                std::fs::read(file).unwrap().len()
            })
            .collect()
    };
    // The saved inputs are the culprits themselves: rebuilt from their index, each has
    // the length that makes the canary fail that way.
    let panics = lengths("panic");
    assert!(
        !panics.is_empty() && panics.iter().all(|n| n % 13 == 3),
        "{panics:?}"
    );
    let crashes = lengths("crash");
    assert!(crashes.iter().any(|n| n % 29 == 5), "an abort: {crashes:?}");
    assert!(
        crashes.iter().any(|n| n % 31 == 7),
        "a failed allocation: {crashes:?}"
    );
    assert!(
        crashes.iter().all(|n| n % 29 == 5 || n % 31 == 7),
        "{crashes:?}"
    );
    let allocation = findings.iter().find(|f| {
        f["kind"] == "crash" && f["detail"].as_str().unwrap().contains("memory allocation")
    });
    assert!(
        allocation.is_some(),
        "the allocation failure is named: {findings:?}"
    );
    let hangs = lengths("hang");
    assert!(
        !hangs.is_empty() && hangs.iter().all(|n| n % 37 == 11),
        "{hangs:?}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}
