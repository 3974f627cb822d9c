//! Tests on the committed export of `tests/fixtures/smoke-all` (written by
//! `tests/make_fixture.py`): tract's actions equal the recorded PyTorch and onnxruntime
//! actions, any batch size works, bad manifests and inputs are errors that name the problem.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::{samples, Input, KindLayout, Manifest, OnnxPolicy, PolicyError};

fn fixture() -> PathBuf {
    // NOTE: the run-time variable first (cargo sets it for `cargo test`): a test binary that a
    // shared target dir reuses across clones at other paths keeps the compile-time one.
    let manifest = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string());
    Path::new(&manifest).join("tests/fixtures/smoke-all")
}

#[test]
fn tract_acts_like_pytorch_and_onnxruntime_on_the_recorded_observations() {
    let policy = OnnxPolicy::load(fixture()).unwrap();
    assert_eq!(policy.kinds().collect::<Vec<_>>(), ["catcher", "communication", "observer", "runner"]);
    let diffs = samples::max_abs_diff(&policy).unwrap();
    assert_eq!(diffs.len(), 4);
    for (kind, by_reference) in diffs {
        assert_eq!(by_reference.keys().collect::<Vec<_>>(), ["onnxruntime", "torch"], "{kind}");
        for (reference, d) in by_reference {
            assert!(d <= 1e-5, "{kind} vs {reference}: {d}");
        }
    }
}

#[test]
fn one_row_at_a_time_gives_the_rows_of_the_batch() {
    let policy = OnnxPolicy::load(fixture()).unwrap();
    let recorded = samples::read(&fixture().join("samples.safetensors")).unwrap();
    let actor = policy.actor("communication").unwrap();
    let rec = &recorded["communication"];
    let inputs: Vec<Input> = actor.inputs().iter().map(|s| rec.inputs[&s.name].input()).collect();
    let batch = actor.act(rec.rows, &inputs).unwrap();
    assert_eq!(batch.len(), rec.rows * actor.act_dim());
    assert!(batch.iter().all(|a| (-1.0..=1.0).contains(a)));
    for row in [0, rec.rows - 1] {
        let one: Vec<Input> = actor
            .inputs()
            .iter()
            .map(|s| {
                let n = s.row_len();
                match rec.inputs[&s.name].input() {
                    Input::U8(x) => Input::U8(&x[row * n..(row + 1) * n]),
                    Input::F32(x) => Input::F32(&x[row * n..(row + 1) * n]),
                    Input::Bool(x) => Input::Bool(&x[row * n..(row + 1) * n]),
                }
            })
            .collect();
        let got = actor.act(1, &one).unwrap();
        let want = &batch[row * actor.act_dim()..(row + 1) * actor.act_dim()];
        for (a, b) in got.iter().zip(want) {
            assert!((a - b).abs() <= 1e-6, "row {row}: {got:?} vs {want:?}");
        }
    }
    assert!(actor.act(0, &inputs).unwrap().is_empty() || rec.rows == 0);
}

#[test]
fn wrong_inputs_are_errors_naming_the_kind_and_input() {
    let policy = OnnxPolicy::load(fixture()).unwrap();
    let actor = policy.actor("catcher").unwrap();
    let grid = vec![0u8; 2 * 16 * 16];
    let vec = vec![0f32; 2 * 9];
    let runners = vec![0f32; 2 * 11]; // 11 fields per runner entry (layout corral/v2)
    let mask = vec![true; 2];
    assert!(actor.act(2, &[Input::U8(&grid), Input::F32(&vec), Input::F32(&runners), Input::Bool(&mask)]).is_ok());
    let short = actor.act(2, &[Input::U8(&grid), Input::F32(&vec[..9]), Input::F32(&runners), Input::Bool(&mask)]);
    let msg = short.unwrap_err().to_string();
    assert_eq!(msg, "kind catcher: input vec: 9 values given, 18 expected for (2, 9)");
    let dtype = actor.act(2, &[Input::F32(&vec), Input::F32(&vec), Input::F32(&runners), Input::Bool(&mask)]);
    assert_eq!(dtype.unwrap_err().to_string(), "kind catcher: input grid: dtype float32 given, uint8 expected");
    let few = actor.act(2, &[Input::U8(&grid)]).unwrap_err().to_string();
    assert!(few.starts_with("kind catcher: input *: 1 inputs given, the actor takes 4"), "{few}");
}

#[test]
fn bad_manifests_are_errors_naming_the_file() {
    let dir = std::env::temp_dir().join(format!("corral-policy-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = OnnxPolicy::load(dir.join("nowhere")).unwrap_err();
    assert!(matches!(missing, PolicyError::Io { .. }) && missing.to_string().contains("manifest.json"), "{missing}");
    let text = std::fs::read_to_string(fixture().join("manifest.json")).unwrap();
    std::fs::write(dir.join("manifest.json"), text.replace("corral-onnx/v1", "corral-onnx/v0")).unwrap();
    let old = OnnxPolicy::load(&dir).unwrap_err().to_string();
    assert!(old.contains("format \"corral-onnx/v0\", this build reads \"corral-onnx/v1\""), "{old}");
    std::fs::write(dir.join("manifest.json"), "{\"format\": \"corral-onnx/v1\"}").unwrap();
    let shape = OnnxPolicy::load(&dir).unwrap_err().to_string();
    assert!(shape.contains("not a corral-onnx manifest: missing field"), "{shape}");
    std::fs::write(dir.join("manifest.json"), &text).unwrap();
    let no_onnx = OnnxPolicy::load(&dir).unwrap_err().to_string();
    assert!(no_onnx.contains("cannot load the ONNX actor of kind catcher"), "{no_onnx}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_scenario_with_other_observations_is_named_in_one_line() {
    let policy = OnnxPolicy::load(fixture()).unwrap();
    let m: &Manifest = policy.manifest();
    let mut layouts: BTreeMap<String, KindLayout> = m.kinds.iter().map(|(k, e)| (k.clone(), e.layout.clone())).collect();
    let (version, cats) = (m.layout_version.clone(), m.categories.clone());
    assert!(policy.check("same", &version, &cats, &layouts).is_ok());
    layouts.get_mut("runner").unwrap().count = 5; // counts may differ: the actors run per robot
    assert!(policy.check("more-runners", &version, &cats, &layouts).is_ok());
    layouts.get_mut("observer").unwrap().grid_size = 100;
    let msg = policy.check("big-grid", &version, &cats, &layouts).unwrap_err().to_string();
    assert!(msg.ends_with("does not fit scenario big-grid: observer grid size 24 (export) vs 100"), "{msg}");
    assert!(!msg.contains('\n'));
    layouts.remove("observer");
    let msg = policy.check("no-observers", &version, &cats, &layouts).unwrap_err().to_string();
    assert!(msg.ends_with("the scenario has no observer robots"), "{msg}");
    let msg = policy.check("v0", "corral/v0", &cats, &layouts).unwrap_err().to_string();
    assert!(msg.ends_with(&format!("observation layout {version} (export) vs corral/v0")), "{msg}");
}
