//! The output field table: the buffers, their sizes and the observation spec agree with it.

use std::collections::BTreeSet;

use corral_sim::fields::{field_specs, FieldSpec, STATE_DIM};
use corral_sim::output::StepOutput;
use corral_sim::testing::repo_path;
use corral_sim::{ObsSpec, RobotKind, ScenarioConfig};

fn cfg() -> ScenarioConfig {
    ScenarioConfig::from_file(repo_path("scenarios/smoke-all.toml")).expect("scenario")
}

#[test]
fn the_buffers_are_the_table_specs_in_the_same_order() {
    let (cfg, envs) = (cfg(), 3);
    let out = StepOutput::new(&cfg, envs);
    let fields = out.fields();
    let specs = field_specs(&cfg);
    assert_eq!(fields.len(), specs.len());
    for (f, s) in fields.iter().zip(&specs) {
        assert_eq!((f.key(), f.data.dtype(), &f.shape), (s.key(), s.dtype, &s.shape));
        assert_eq!(f.data.len(), envs * s.shape.iter().product::<usize>(), "{}", s.key());
    }
    let bytes: usize = fields.iter().map(|f| f.data.bytes().len()).sum();
    assert_eq!(StepOutput::bytes_for(&cfg, envs), Some(bytes as u64));
    let keys: BTreeSet<String> = specs.iter().map(FieldSpec::key).collect();
    assert_eq!(keys.len(), specs.len(), "flat names are unique");
}

#[test]
fn the_obs_spec_lists_every_field_of_the_table() {
    let cfg = cfg();
    let spec = ObsSpec::new(&cfg);
    for f in field_specs(&cfg) {
        let buffers = match f.kind {
            Some(k) => &spec.kinds[k as usize].buffers,
            None => &spec.buffers,
        };
        let b = buffers.get(f.name).unwrap_or_else(|| panic!("{} missing from the spec", f.key()));
        assert_eq!((b.dtype, &b.shape), (f.dtype.numpy(), &f.shape), "{}", f.key());
    }
    let listed: usize = spec.buffers.len() + spec.kinds.iter().map(|k| k.buffers.len()).sum::<usize>();
    assert_eq!(listed, field_specs(&cfg).len());
}

#[test]
fn initial_values_come_from_the_table() {
    let out = StepOutput::new(&cfg(), 2);
    assert!(out.metrics.iter().all(|m| m.is_nan()));
    assert!(out.terminated.iter().all(|t| !t));
    assert_eq!(out.kind(RobotKind::Catcher).dims.robots * 2 * STATE_DIM, out.kind(RobotKind::Catcher).state.len());
}
