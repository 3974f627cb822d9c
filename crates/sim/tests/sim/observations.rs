//! Observations in the arena: relay of observer reports, latency, given/none modes, grids.

use corral_sim::output::StepOutput;
use corral_sim::RobotKind::*;

use super::*;

/// Ends in the `[comms]` table, so extra lines given to `relay_scene` land there.
const RELAY: &str = "[robots.catcher]\ngrid = { size = 4, cell = 0.5 }\n\
    [robots.communication]\ngrid = { size = 4, cell = 0.5 }\n\
    [robots.observer]\ngrid = { size = 24, cell = 0.5 }\n\
    [comms]\nrange = 5.0\ndirect_range = 1.0\n";

/// Observer at (5, 5) sees the runner at (8, 5); the comm robot at (5, 9) is 4 m from the
/// observer; catcher 0 at (8, 12) is 4.2 m from the comm robot, catcher 1 at (18, 18) far
/// from everyone. Neither catcher's 2 m window holds the runner.
fn relay_scene(extra: &str) -> (Arena, StepOutput) {
    relay_scene_facing(extra, 0.0)
}

/// `relay_scene` with catcher 0 heading `theta`.
fn relay_scene_facing(extra: &str, theta: f32) -> (Arena, StepOutput) {
    let cfg = config([2, 1, 1, 1], &format!("{RELAY}{extra}"));
    let arena = Scene::new()
        .with(Catcher, at(8.0, 12.0, theta))
        .with(Catcher, at(18.0, 18.0, 0.0))
        .with(Observer, up(5.0, 5.0, 5.0))
        .with(Communication, at(5.0, 9.0, 0.0))
        .with(Runner, at(8.0, 5.0, 0.0))
        .build(&cfg);
    (arena, StepOutput::new(&cfg, 1))
}

/// `(mask, age)` of the first runner entry of catcher `c` (age over `comms.max_age`).
fn catcher_knows(out: &StepOutput, c: usize) -> (bool, f32) {
    let k = out.kind(Catcher);
    (k.runners_mask[c * k.dims.runner_cap], k.runners[c * k.dims.runner_cap * corral_sim::obs::RUNNER_DIM + 5])
}

#[test]
fn catcher_in_relay_range_receives_the_observer_report() {
    let (mut arena, mut out) = relay_scene("");
    out.write_env(0, &mut arena);
    assert_eq!(catcher_knows(&out, 0), (true, 0.0), "catcher 0 is within C2 of the comm robot");
    let k = out.kind(Catcher);
    let entry = &k.runners[..corral_sim::obs::RUNNER_DIM];
    assert!((entry[0] - 8.0 / 20.0).abs() < 1e-6 && (entry[1] - 5.0 / 20.0).abs() < 1e-6, "{entry:?}");
    // Runner 7 m behind catcher 0 (heading +x, runner at -y): forward 0, left -7 m.
    assert!(entry[2].abs() < 1e-6 && (entry[3] + 7.0 / 20.0).abs() < 1e-6, "{entry:?}");
}

#[test]
fn catcher_out_of_every_comm_range_receives_nothing() {
    let (mut arena, mut out) = relay_scene("");
    for _ in 0..5 {
        drive(&mut arena, 1, IDLE);
        out.write_env(0, &mut arena);
        assert!(!catcher_knows(&out, 1).0, "catcher 1 is out of range of every comm robot");
    }
}

#[test]
fn no_comm_robot_in_range_of_the_observer_means_no_report() {
    // Same scene with C2 = 3.5 m: the observer (4 m from the comm robot) cannot reach it.
    let cfg = config([2, 1, 1, 1], &RELAY.replace("range = 5.0", "range = 3.5"));
    let mut arena = Scene::new()
        .with(Catcher, at(8.0, 12.0, 0.0))
        .with(Catcher, at(18.0, 18.0, 0.0))
        .with(Observer, up(5.0, 5.0, 5.0))
        .with(Communication, at(5.0, 9.0, 0.0))
        .with(Runner, at(8.0, 5.0, 0.0))
        .build(&cfg);
    let mut out = StepOutput::new(&cfg, 1);
    out.write_env(0, &mut arena);
    assert!(!catcher_knows(&out, 0).0);
}

#[test]
fn reports_arrive_after_the_configured_latency() {
    let (mut arena, mut out) = relay_scene("latency_steps = 3\n");
    out.write_env(0, &mut arena);
    assert!(!catcher_knows(&out, 0).0, "nothing has arrived at step 0");
    for step in 1..=2 {
        drive(&mut arena, 1, IDLE);
        out.write_env(0, &mut arena);
        assert!(!catcher_knows(&out, 0).0, "nothing has arrived at step {step}");
    }
    drive(&mut arena, 1, IDLE);
    out.write_env(0, &mut arena);
    let (known, age) = catcher_knows(&out, 0);
    assert!(known, "the step-0 report arrives at step 3");
    assert!((age - 0.3 / 10.0).abs() < 1e-6, "it is 3 steps (0.3 s of max_age 10 s) old, got {age}");
}

#[test]
fn reports_age_over_max_age_and_expire_after_it() {
    let (mut arena, mut out) = relay_scene("max_age = 0.5
");
    out.write_env(0, &mut arena);
    assert_eq!(catcher_knows(&out, 0), (true, 0.0));
    // The observer flies away from the runner (-x at full speed) until its 12 m footprint
    // loses it: no fresh report reaches catcher 0 after that, so its entry ages by 0.1 s per
    // step over max_age 0.5 s (the age entry is age / max_age), then is dropped.
    let away: [&[f32]; 4] = [&[0.0, 0.0], &[-1.0, 0.0, 0.0], &[0.0, 0.0], &[0.0, 0.0]];
    let mut ages = Vec::new();
    for _ in 0..30 {
        drive(&mut arena, 1, away);
        out.write_env(0, &mut arena);
        ages.push(catcher_knows(&out, 0));
    }
    let last_known = ages.iter().rposition(|k| k.0).expect("known for a while");
    assert!(ages[last_known].1 <= 1.0 && ages[last_known].1 > 0.5, "{ages:?}");
    assert!(ages[last_known + 1..].iter().all(|k| !k.0), "expired for good: {ages:?}");
    assert!(ages.windows(2).take(last_known).all(|w| w[1].1 >= w[0].1), "ages only grow: {ages:?}");
}

#[test]
fn without_comm_robots_observer_reports_reach_every_catcher() {
    // Stage 2 of the paper: observers but no communication robots. Catcher 1 is 14 m from the
    // observer (far beyond direct_range) and still learns where the runner is.
    let cfg = config([2, 1, 0, 1], RELAY);
    let mut arena = Scene::new()
        .with(Catcher, at(8.0, 12.0, 0.0))
        .with(Catcher, at(18.0, 18.0, 0.0))
        .with(Observer, up(5.0, 5.0, 5.0))
        .with(Runner, at(8.0, 5.0, 0.0))
        .build(&cfg);
    let mut out = StepOutput::new(&cfg, 1);
    out.write_env(0, &mut arena);
    assert!(catcher_knows(&out, 0).0 && catcher_knows(&out, 1).0);
}

#[test]
fn given_positions_reach_every_catcher_and_none_removes_them() {
    let (mut arena, mut out) = relay_scene("runner_positions = \"given\"\n");
    out.write_env(0, &mut arena);
    assert!(catcher_knows(&out, 0).0 && catcher_knows(&out, 1).0);
    let (mut arena, mut out) = relay_scene("runner_positions = \"none\"\n");
    out.write_env(0, &mut arena);
    assert!(!catcher_knows(&out, 0).0 && !catcher_knows(&out, 1).0);
    let o = out.kind(Observer);
    assert!(!o.runners_mask[0], "zero-range sensing hides runners from observers too");
}

#[test]
fn observer_grid_is_north_up_and_ground_grid_turns_with_heading() {
    use corral_sensors::Category;
    let cfg = config([1, 1, 0, 1], "[robots.observer]\ngrid = { size = 20, cell = 1.0 }\n[robots.catcher]\ngrid = { size = 10, cell = 1.0 }\n");
    // Runner 4 m north of the observer and 4 m to the left of a catcher facing east.
    let mut arena = Scene::new()
        .with(Catcher, at(10.0, 6.0, 0.0))
        .with(Observer, up(10.0, 6.0, 5.0))
        .with(Runner, at(10.0, 10.0, 0.0))
        .build(&cfg);
    let mut out = StepOutput::new(&cfg, 1);
    out.write_env(0, &mut arena);
    let runner = Category::Runner.bit();
    let og = &out.kind(Observer).grid;
    let cell = |g: &[u8], n: usize, r: usize, c: usize| g[r * n + c];
    // North-up, 1 m cells, observer at the centre (row/col 10): the runner covers rows 5..7.
    assert!(cell(og, 20, 5, 9) & runner != 0 && cell(og, 20, 5, 10) & runner != 0, "runner north = low rows");
    assert!(cell(og, 20, 14, 10) & runner == 0, "nothing south");
    let cg = &out.kind(Catcher).grid;
    // Heading east: the runner 4 m to the left lands in the low columns of the middle rows.
    assert!(cell(cg, 10, 4, 0) & runner != 0 || cell(cg, 10, 5, 0) & runner != 0, "runner to the left = low columns");
    assert!(cg.iter().all(|c| c & Category::Catcher.bit() == 0), "a robot does not see itself");
    assert!(cg.iter().any(|c| c & Category::Observer.bit() != 0), "the observer overhead is drawn");
}

#[test]
fn walls_show_up_in_the_grid() {
    use corral_sensors::Category;
    let cfg = config([1, 0, 0, 0], "[robots.catcher]\ngrid = { size = 8, cell = 0.5 }\n");
    let mut arena = Scene::new().with(Catcher, at(1.0, 10.0, std::f32::consts::PI)).build(&cfg);
    let mut out = StepOutput::new(&cfg, 1);
    out.write_env(0, &mut arena);
    let g = &out.kind(Catcher).grid;
    // Facing -x, 1 m from the wall at x = 0: rows 0..2 (2 m..1 m ahead) are wall, the far rows are not.
    assert!((0..8).all(|c| g[c] & Category::Wall.bit() != 0), "front row is wall");
    assert!((0..8).all(|c| g[7 * 8 + c] & Category::Wall.bit() == 0), "rear row is floor");
}

#[test]
fn localisation_and_sensor_noise_perturb_observations_only() {
    let noisy = "[randomization]\nlocalisation_noise = 0.5\nsensor_noise = 0.5\n";
    let build = |extra: &str| {
        let cfg = config([1, 0, 0, 1], &format!("[robots.catcher]\ngrid = {{ size = 16, cell = 0.5 }}\n{extra}"));
        let arena = Scene::new().with(Catcher, at(3.0, 3.0, 0.0)).with(Runner, at(6.0, 3.0, 0.0)).build(&cfg);
        (arena, StepOutput::new(&cfg, 1))
    };
    let (mut clean, mut out_clean) = build("");
    let (mut noisy_arena, mut out_noisy) = build(noisy);
    out_clean.write_env(0, &mut clean);
    out_noisy.write_env(0, &mut noisy_arena);
    let (c, n) = (out_clean.kind(Catcher), out_noisy.kind(Catcher));
    assert_eq!(c.vec[0], 3.0 / 20.0, "clean x is exact");
    assert_ne!(c.vec[0], n.vec[0], "localisation noise moves the observed position");
    assert_eq!(c.state, n.state, "the true state is untouched");
    let bits = |g: &[u8]| g.iter().filter(|b| **b != 0).count();
    assert!(bits(&n.grid) < bits(&c.grid), "sensor noise drops cells: {} vs {}", bits(&n.grid), bits(&c.grid));
    // Same seed, same noise.
    let (mut again, mut out_again) = build(noisy);
    out_again.write_env(0, &mut again);
    assert_eq!(out_again.kind(Catcher).vec, n.vec);
    assert_eq!(out_again.kind(Catcher).grid, n.grid);
}

/// `(x, assigned)` of every valid runner entry of robot `j` of `kind`.
fn runner_entries(out: &StepOutput, kind: corral_sim::RobotKind, j: usize) -> Vec<(f32, f32)> {
    let k = out.kind(kind);
    let (cap, dim) = (k.dims.runner_cap, corral_sim::obs::RUNNER_DIM);
    let assigned = corral_sim::obs::RUNNER_FIELDS.iter().position(|f| *f == "assigned").expect("assigned field");
    (0..cap)
        .filter(|s| k.runners_mask[j * cap + s])
        .map(|s| {
            let e = &k.runners[(j * cap + s) * dim..(j * cap + s + 1) * dim];
            (e[0] * 20.0, e[assigned])
        })
        .collect()
}

#[test]
fn an_observer_is_told_which_runner_it_follows_and_nobody_else_is() {
    // Observer 0 starts over runner 1 (x = 15), observer 1 over runner 0 (x = 4): the reset
    // pairs them nearest first, so each observer's entry of its own runner reads 1.
    let cfg = config([1, 2, 0, 2], "[comms]\nrunner_positions = \"given\"\n");
    let mut arena = Scene::new()
        .with(Catcher, at(10.0, 10.0, 0.0))
        .with(Observer, up(15.0, 15.0, 5.0))
        .with(Observer, up(4.0, 4.0, 5.0))
        .with(Runner, at(4.0, 5.0, 0.0))
        .with(Runner, at(15.0, 14.0, 0.0))
        .build(&cfg);
    let mut out = StepOutput::new(&cfg, 1);
    for _ in 0..3 {
        out.write_env(0, &mut arena);
        let mut o0 = runner_entries(&out, Observer, 0);
        let mut o1 = runner_entries(&out, Observer, 1);
        o0.sort_by(|a, b| a.0.total_cmp(&b.0));
        o1.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert_eq!(o0.len(), 2, "{o0:?}");
        assert!(o0[0].1 == 0.0 && o0[1].1 == 1.0, "observer 0 follows the runner at x = 15: {o0:?}");
        assert!(o1[0].1 == 1.0 && o1[1].1 == 0.0, "observer 1 follows the runner at x = 4: {o1:?}");
        let c = runner_entries(&out, Catcher, 0);
        assert!(c.len() == 2 && c.iter().all(|e| e.1 == 0.0), "catchers follow nobody: {c:?}");
        drive(&mut arena, 1, IDLE);
    }
}

/// The network-form grid of `grid` (bit masks, `n × n`) computed cell by cell: channel c
/// of block (bi, bj) is 1 iff bit c is set in a cell of rows `bi·p..`, columns `bj·p..`.
fn pooled_by_hand(grid: &[u8], n: usize, p: usize) -> Vec<u8> {
    let side = n.div_ceil(p);
    let mut out = vec![0u8; corral_sensors::Category::COUNT * side * side];
    for c in 0..corral_sensors::Category::COUNT {
        for bi in 0..side {
            for bj in 0..side {
                let any = (bi * p..((bi + 1) * p).min(n))
                    .any(|i| (bj * p..((bj + 1) * p).min(n)).any(|j| grid[i * n + j] >> c & 1 == 1));
                out[(c * side + bi) * side + bj] = any as u8;
            }
        }
    }
    out
}

#[test]
fn the_network_form_grid_is_the_or_pool_of_each_category_bit() {
    // Catcher grid 10 pooled by 3 (a short last block of 1 cell), observer 24 by 4, comm
    // robot off (pool 0: an empty buffer); a runner, an observer overhead and walls in view.
    let cfg = config(
        [2, 1, 1, 1],
        "[robots.catcher]\ngrid = { size = 10, cell = 0.5, pool = 3 }\n\
         [robots.communication]\ngrid = { size = 4, cell = 0.5 }\n\
         [robots.observer]\ngrid = { size = 24, cell = 0.5, pool = 4 }\n",
    );
    let mut arena = Scene::new()
        .with(Catcher, at(1.5, 3.0, 0.3))
        .with(Catcher, at(6.0, 5.0, 2.0))
        .with(Observer, up(4.0, 4.0, 5.0))
        .with(Communication, at(9.0, 9.0, 0.0))
        .with(Runner, at(3.0, 3.5, 0.0))
        .build(&cfg);
    let mut out = StepOutput::new(&cfg, 1);
    let mut seen = 0;
    for _ in 0..5 {
        drive(&mut arena, 1, IDLE);
        out.write_env(0, &mut arena);
        for (kind, n, p) in [(Catcher, 10usize, 3usize), (Observer, 24, 4)] {
            let k = out.kind(kind);
            let (cells, side) = (n * n, n.div_ceil(p));
            let len = corral_sensors::Category::COUNT * side * side;
            assert_eq!(k.grid_channels.len(), k.dims.robots * len, "{kind:?}");
            for j in 0..k.dims.robots {
                let grid = &k.grid[j * cells..(j + 1) * cells];
                assert_eq!(&k.grid_channels[j * len..(j + 1) * len], pooled_by_hand(grid, n, p).as_slice(), "{kind:?} {j}");
                seen += grid.iter().filter(|c| **c != 0).count();
            }
        }
        assert!(out.kind(Communication).grid_channels.is_empty(), "pool 0 writes no network-form grid");
    }
    assert!(seen > 0, "the grids saw something");
}

#[test]
fn a_grid_pool_larger_than_the_grid_is_refused_with_its_key() {
    let text = "[robots.catcher]\ngrid = { size = 8, cell = 0.5, pool = 9 }\n";
    let err = ScenarioConfig::from_toml_str(text, "test", &[]).map(|_| ()).unwrap_err().to_string();
    assert!(err.contains("robots.catcher.grid.pool"), "{err}");
}

/// The velocity fields `vx, vy, v_forward, v_left` of catcher `c`'s first runner entry.
fn catcher_entry_velocity(out: &StepOutput, c: usize) -> [f32; 4] {
    let k = out.kind(Catcher);
    let dim = corral_sim::obs::RUNNER_DIM;
    let col = |f: &str| corral_sim::obs::RUNNER_FIELDS.iter().position(|x| *x == f).expect(f);
    let entry = &k.runners[c * k.dims.runner_cap * dim..][..dim];
    ["vx", "vy", "v_forward", "v_left"].map(|f| entry[col(f)])
}

#[test]
fn relayed_reports_carry_the_runner_velocity_only_when_asked() {
    // The runner drives +x at half speed for 3 steps; catcher 0 faces +y (pi/2), so in its
    // frame the runner moves to its right: v_forward 0, v_left -vx. The report travels the
    // relay (observer -> comm robot -> catcher 0) with the velocity of its detection.
    let scene = |extra: &str| relay_scene_facing(extra, std::f32::consts::FRAC_PI_2);
    let run = [&[0.0, 0.0][..], &[0.0, 0.0, 0.0], &[0.0, 0.0], &[0.5, 0.0]];
    let (mut arena, mut out) = scene("runner_velocity = true\n");
    drive(&mut arena, 3, run);
    out.write_env(0, &mut arena);
    let r = arena.robots().of(Runner)[0];
    let vmax = arena.config().robots.runner.max_speed;
    assert!(r.vel[0] > 0.5, "the runner moves: {:?}", r.vel);
    let [vx, vy, fwd, left] = catcher_entry_velocity(&out, 0);
    assert!(catcher_knows(&out, 0).0);
    assert!((vx - r.vel[0] / vmax).abs() < 1e-5 && (vy - r.vel[1] / vmax).abs() < 1e-5, "{vx} {vy} vs {:?}", r.vel);
    assert!(fwd.abs() < 1e-5 && (left + vx).abs() < 1e-5, "frame: forward {fwd}, left {left}");
    let (mut arena, mut out) = scene("");
    drive(&mut arena, 3, run);
    out.write_env(0, &mut arena);
    assert!(catcher_knows(&out, 0).0);
    assert_eq!(catcher_entry_velocity(&out, 0), [0.0; 4], "off by default");
}
