//! Tests of scenario loading, overrides and validation errors.

use super::*;

fn scenarios_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(crate::testing::repo_path("scenarios"))
}

fn err(text: &str) -> ScenarioError {
    ScenarioConfig::from_toml_str(text, "test.toml", &[]).expect_err("should be rejected")
}

#[test]
fn every_shipped_scenario_loads() {
    let mut seen = 0;
    for entry in std::fs::read_dir(scenarios_dir()).expect("scenarios/ exists") {
        let path = entry.expect("dir entry").path();
        if path.extension().is_some_and(|e| e == "toml") {
            let cfg = ScenarioConfig::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
            assert!(cfg.id.ends_with("_v1"), "{}: id `{}` is not versioned", path.display(), cfg.id);
            seen += 1;
        }
    }
    assert!(seen >= 6, "expected the shipped scenarios, found {seen}");
}

#[test]
fn paper_sim_matches_table_two() {
    let cfg = ScenarioConfig::from_file(scenarios_dir().join("paper-sim.toml")).expect("loads");
    assert_eq!((cfg.arena.width, cfg.arena.height), (50.0, 50.0));
    assert_eq!(cfg.arena.obstacles.count, 20);
    assert_eq!(
        [cfg.robots.catcher.count, cfg.robots.observer.count, cfg.robots.communication.count, cfg.robots.runner.count],
        [3, 2, 2, 2]
    );
    assert_eq!(
        [cfg.robots.catcher.max_speed, cfg.robots.observer.max_speed, cfg.robots.communication.max_speed, cfg.robots.runner.max_speed],
        [2.0, 5.0, 1.8, 2.2]
    );
    assert_eq!(cfg.robots.observer.grid.size, 100);
    assert_eq!(cfg.comms.range, 45.0);
}

#[test]
fn empty_file_gives_the_defaults() {
    let cfg = ScenarioConfig::from_toml_str("", "empty.toml", &[]).expect("defaults are valid");
    assert_eq!(cfg, ScenarioConfig::default());
}

#[test]
fn partial_robot_section_keeps_the_kind_defaults() {
    let cfg = ScenarioConfig::from_toml_str("[robots.runner]\ncount = 4\n", "t.toml", &[]).expect("valid");
    assert_eq!(cfg.robots.runner.count, 4);
    assert_eq!(cfg.robots.runner.max_speed, 2.2);
    assert_eq!(cfg.robots.runner.grid.size, 40);
}

#[test]
fn unknown_key_names_file_and_key() {
    let e = err("[robots.catcher]\nmax_spead = 3.0\n");
    assert_eq!(e.file, "test.toml");
    assert_eq!(e.key, "robots.catcher.max_spead");
    assert!(e.reason.contains("max_spead"), "{e}");
    let e = err("colour = 3\n");
    assert!(e.reason.contains("colour"), "{e}");
}

#[test]
fn wrong_type_names_the_key() {
    let e = err("[arena]\nwidth = \"wide\"\n");
    assert_eq!(e.key, "arena.width");
    assert!(e.reason.contains("invalid type"), "{e}");
    let e = err("[arena.obstacles]\nshape = \"triangle\"\n");
    assert_eq!(e.key, "arena.obstacles.shape");
}

#[test]
fn negative_speed_is_rejected() {
    let e = err("[robots.runner]\nmax_speed = -1.0\n");
    assert_eq!(e.key, "robots.runner.max_speed");
    assert!(e.reason.contains(">= 0"), "{e}");
}

#[test]
fn more_robots_than_fit_is_rejected() {
    let e = err("[arena]\nwidth = 5.0\nheight = 5.0\n[robots.catcher]\ncount = 40\n");
    assert_eq!(e.key, "robots");
    assert!(e.reason.contains("do not fit"), "{e}");
}

#[test]
fn too_fast_for_one_substep_is_rejected_with_advice() {
    let e = err("[robots.catcher]\nmax_speed = 20.0\n");
    assert_eq!(e.key, "robots.catcher.max_speed");
    assert!(e.reason.contains("substeps"), "{e}");
    ScenarioConfig::from_toml_str("[arena]\nsubsteps = 4\n[robots.catcher]\nmax_speed = 20.0\n", "t", &[])
        .expect("enough sub-steps make it valid");
}

#[test]
fn syntax_error_reports_the_line() {
    let e = err("[arena]\nwidth = = 3\n");
    assert!(e.reason.contains("line 2"), "{e}");
}

#[test]
fn overrides_apply_and_are_validated() {
    let o = |k: &str, v: toml::Value| (k.to_string(), v);
    let cfg = ScenarioConfig::from_toml_str("", "t", &[o("arena.obstacles.count", toml::Value::Integer(5))])
        .expect("valid override");
    assert_eq!(cfg.arena.obstacles.count, 5);
    let cfg = cfg.with_overrides(&[o("arena.width", toml::Value::Integer(30))], "<override>").expect("int to float");
    assert_eq!(cfg.arena.width, 30.0);
    let e = cfg.with_overrides(&[o("arena.widht", toml::Value::Float(3.0))], "<override>").expect_err("typo");
    assert!(e.reason.contains("widht") && e.file == "<override>", "{e}");
    let e = cfg.with_overrides(&[o("arena.width.x", toml::Value::Float(3.0))], "<override>").expect_err("not a table");
    assert_eq!(e.key, "arena.width.x");
}

#[test]
fn config_round_trips_through_toml() {
    let cfg = ScenarioConfig::from_file(scenarios_dir().join("indoor.toml")).expect("loads");
    let again = ScenarioConfig::from_toml_str(&cfg.to_toml_string(), "again", &[]).expect("reloads");
    assert_eq!(cfg, again);
}
