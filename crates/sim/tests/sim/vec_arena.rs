//! Batched stepping: determinism across thread counts, resets, auto-reset, bad actions.

use corral_sim::{AutoReset, SimError, StepOutput, VecArena, VecArenaOptions};
use rand::{RngExt, SeedableRng};

use super::*;

fn scenario(name: &str) -> ScenarioConfig {
    ScenarioConfig::from_file(crate::repo_path(&format!("scenarios/{name}.toml"))).expect("loads")
}

fn random_actions(cfg: &ScenarioConfig, envs: usize, rng: &mut rand_pcg::Pcg64Mcg) -> [Vec<f32>; 4] {
    RobotKind::ALL.map(|k| (0..envs * cfg.robots.count(k) * k.act_dim()).map(|_| rng.random_range(-1.2..1.2)).collect())
}

fn step(v: &mut VecArena, a: &[Vec<f32>; 4]) -> Result<StepOutput, SimError> {
    v.step([&a[0], &a[1], &a[2], &a[3]]).cloned()
}

/// Every buffer of a step output as bytes: the field table's whole list (`StepOutput::fields`),
/// so a new field is in the fingerprint without a line here.
fn fingerprint(out: &StepOutput) -> Vec<u8> {
    out.fields().iter().flat_map(|f| f.data.bytes().iter().copied()).collect()
}

fn run(name: &str, envs: usize, threads: usize, steps: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut cfg = scenario(name);
    cfg.episode.max_steps = 60; // exercise auto-reset inside the run
    let opts = VecArenaOptions { threads: Some(threads), ..Default::default() };
    let mut v = VecArena::new(cfg.clone(), envs, seed, opts).expect("builds");
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let mut prints = vec![fingerprint(v.output())];
    for _ in 0..steps {
        let a = random_actions(&cfg, envs, &mut rng);
        prints.push(fingerprint(&step(&mut v, &a).expect("steps")));
    }
    prints
}

#[test]
fn same_seed_is_bitwise_identical_across_thread_counts() {
    for name in ["paper-sim", "smoke-all"] {
        let one = run(name, 6, 1, 150, 42);
        let two = run(name, 6, 2, 150, 42);
        assert_eq!(one.len(), two.len());
        for (t, (a, b)) in one.iter().zip(&two).enumerate() {
            assert!(a == b, "{name}: step {t} differs between 1 and 2 threads");
        }
    }
}

#[test]
fn different_seeds_give_different_episodes() {
    assert_ne!(run("smoke-all", 2, 1, 5, 1), run("smoke-all", 2, 1, 5, 2));
}

#[test]
fn reset_with_seed_replays_a_fresh_vec_arena() {
    let cfg = scenario("smoke-all");
    let mut a = VecArena::new(cfg.clone(), 3, 5, VecArenaOptions::default()).expect("builds");
    let first = fingerprint(a.output());
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
    for _ in 0..10 {
        step(&mut a, &random_actions(&cfg, 3, &mut rng)).expect("steps");
    }
    assert_eq!(fingerprint(a.reset(Some(5), None).expect("reset")), first);
}

#[test]
fn partial_reset_only_touches_masked_envs() {
    let cfg = scenario("smoke-all");
    let mut v = VecArena::new(cfg.clone(), 3, 5, VecArenaOptions::default()).expect("builds");
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
    for _ in 0..5 {
        step(&mut v, &random_actions(&cfg, 3, &mut rng)).expect("steps");
    }
    let before = v.output().clone();
    let out = v.reset(None, Some(&[false, true, false])).expect("reset");
    assert_eq!(out.reset, vec![false, true, false]);
    assert_eq!(out.episode_step, vec![5, 0, 5]);
    let n = cfg.robots.count(RobotKind::Catcher) * corral_sim::STATE_DIM;
    let c = &out.kinds[0].state;
    assert_eq!(&c[..n], &before.kinds[0].state[..n], "env 0 untouched");
    assert_ne!(&c[n..2 * n], &before.kinds[0].state[n..2 * n], "env 1 got a new episode");
    let e = v.reset(None, Some(&[true])).expect_err("wrong mask length");
    assert!(matches!(e, SimError::MaskLength { expected: 3, got: 1 }), "{e}");
}

#[test]
fn truncation_reports_metrics_then_next_step_auto_resets() {
    let mut cfg = scenario("smoke-2v1");
    cfg.episode.max_steps = 5;
    let mut v = VecArena::new(cfg.clone(), 2, 1, VecArenaOptions::default()).expect("builds");
    let zeros = RobotKind::ALL.map(|k| vec![0.0f32; 2 * cfg.robots.count(k) * k.act_dim()]);
    for t in 1..=4 {
        let out = step(&mut v, &zeros).expect("steps");
        assert!(!out.truncated[0] && !out.episode_done[0], "step {t}");
    }
    let out = step(&mut v, &zeros).expect("steps");
    assert_eq!(out.truncated, vec![true, true]);
    assert_eq!(out.terminated, vec![false, false]);
    assert_eq!(out.episode_done, vec![true, true]);
    assert_eq!(out.metrics[corral_sim::Metric::EpisodeLength as usize], 5.0);
    let out = step(&mut v, &zeros).expect("steps");
    assert_eq!(out.reset, vec![true, true]);
    assert_eq!(out.episode_step, vec![0, 0]);
    assert!(!out.truncated[0] && !out.episode_done[0]);
    assert!(out.metrics.iter().all(|m| m.is_nan()));
}

#[test]
fn disabled_auto_reset_keeps_the_finished_env() {
    let mut cfg = scenario("smoke-2v1");
    cfg.episode.max_steps = 2;
    let opts = VecArenaOptions { autoreset: AutoReset::Disabled, ..Default::default() };
    let mut v = VecArena::new(cfg.clone(), 1, 1, opts).expect("builds");
    let zeros = RobotKind::ALL.map(|k| vec![0.0f32; cfg.robots.count(k) * k.act_dim()]);
    step(&mut v, &zeros).expect("steps");
    assert!(step(&mut v, &zeros).expect("steps").truncated[0]);
    let out = step(&mut v, &zeros).expect("steps");
    assert!(!out.reset[0] && out.episode_step[0] == 3 && out.truncated[0]);
}

#[test]
fn non_finite_actions_are_an_error_and_nothing_moves() {
    let cfg = scenario("smoke-all");
    let mut v = VecArena::new(cfg.clone(), 2, 1, VecArenaOptions::default()).expect("builds");
    let before = fingerprint(v.output());
    let mut a = RobotKind::ALL.map(|k| vec![0.0f32; 2 * cfg.robots.count(k) * k.act_dim()]);
    a[1][4] = f32::NAN; // env 1, observer 0, component 1
    let e = step(&mut v, &a).expect_err("NaN");
    assert!(
        matches!(e, SimError::NonFiniteAction { kind: RobotKind::Observer, env: 1, robot: 0, component: 1, value } if value.is_nan()),
        "{e}"
    );
    assert!(e.to_string().contains("observer") && e.to_string().contains("env 1"), "{e}");
    a[1][4] = f32::INFINITY;
    assert!(step(&mut v, &a).is_err());
    assert_eq!(fingerprint(v.output()), before, "a rejected step changed the world");
}

#[test]
fn wrong_action_length_names_the_kind_and_shape() {
    let cfg = scenario("smoke-all");
    let mut v = VecArena::new(cfg.clone(), 2, 1, VecArenaOptions::default()).expect("builds");
    let mut a = RobotKind::ALL.map(|k| vec![0.0f32; 2 * cfg.robots.count(k) * k.act_dim()]);
    a[0].pop();
    let e = step(&mut v, &a).expect_err("short");
    let msg = e.to_string();
    assert!(msg.contains("catcher") && msg.contains("expected 8") && msg.contains("got 7"), "{msg}");
}

#[test]
fn caught_runners_stay_by_default_and_leave_when_configured() {
    for remove in [false, true] {
        let extra = format!("[episode]\nremove_caught_runners = {remove}\ncatch_radius = 2.0\n");
        let cfg = config([1, 0, 0, 2], &extra);
        let mut arena = Scene::new()
            .with(RobotKind::Catcher, at(5.0, 5.0, 0.0))
            .with(RobotKind::Runner, at(6.5, 5.0, 0.0))
            .with(RobotKind::Runner, at(15.0, 15.0, 0.0))
            .build(&cfg);
        drive(&mut arena, 1, IDLE);
        let alive: Vec<bool> = arena.robots().of(RobotKind::Runner).iter().map(|r| r.alive).collect();
        assert_eq!(alive, vec![!remove, true], "remove_caught_runners = {remove}");
        assert!(!arena.terminated(), "one runner still in play");
    }
}

#[test]
fn removing_every_runner_terminates() {
    let cfg = config([1, 0, 0, 1], "[episode]\nremove_caught_runners = true\n");
    let mut arena = Scene::new().with(RobotKind::Catcher, at(5.0, 5.0, 0.0)).with(RobotKind::Runner, at(6.5, 5.0, 0.0)).build(&cfg);
    drive(&mut arena, 1, IDLE);
    assert!(arena.terminated() && !arena.truncated());
}

#[test]
fn observation_noise_does_not_change_the_dynamics() {
    // Action noise draws from the dynamics stream; sensor, localisation and comm-drop noise
    // from the sensing stream: computing (noisy) observations or not leaves the motion alone.
    let mut cfg = scenario("smoke-all");
    cfg.randomization.action_noise = 0.3;
    cfg.randomization.localisation_noise = 0.2;
    cfg.randomization.sensor_noise = 0.2;
    cfg.comms.drop_per_metre = 0.05;
    let run = |skip_observations: bool| {
        let opts = VecArenaOptions { threads: Some(1), skip_observations, ..Default::default() };
        let mut v = VecArena::new(cfg.clone(), 3, 21, opts).expect("builds");
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(4);
        let mut states = Vec::new();
        for _ in 0..60 {
            let a = random_actions(&cfg, 3, &mut rng);
            let out = step(&mut v, &a).expect("steps");
            for k in RobotKind::ALL {
                states.extend(out.kind(k).state.iter().map(|x| x.to_bits()));
                states.extend(out.kind(k).reward.iter().map(|x| x.to_bits()));
            }
        }
        states
    };
    assert_eq!(run(false), run(true));
}

/// The measured states of env 0 of `out`: what each robot's true-state row says.
fn measured(out: &StepOutput) -> Vec<corral_sim::Measured> {
    let mut states = Vec::new();
    for k in &out.kinds {
        for (row, &alive) in k.state.chunks_exact(corral_sim::STATE_DIM).zip(&k.alive) {
            states.push(corral_sim::Measured {
                pos: [row[0], row[1]],
                z: row[2],
                theta: row[3],
                vel: [row[4], row[5], row[6]],
                alive,
            });
        }
    }
    states
}

#[test]
fn measured_states_give_the_observations_of_the_simulated_step_they_came_from() {
    // Deploy rebuilds observations from measured poses with the simulator's sensor code:
    // fed the states a simulated step produced, an arena that never steps its physics must
    // observe (grids, vectors, relayed entries with their ages, rewards) exactly what the
    // simulated arena observed. paper-sim has the relay and all four kinds; no moving
    // obstacles (the measured arena does not move them).
    let mut cfg = scenario("paper-sim");
    cfg.arena.moving_obstacles.count = 0;
    let opts = VecArenaOptions { threads: Some(1), autoreset: AutoReset::Disabled, ..Default::default() };
    let mut sim = VecArena::new(cfg.clone(), 1, 7, opts).expect("builds");
    let mut deployed = VecArena::new(cfg.clone(), 1, 7, opts).expect("builds");
    assert_eq!(fingerprint(sim.output()), fingerprint(deployed.output()));
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    for t in 0..40 {
        let a = random_actions(&cfg, 1, &mut rng);
        let want = step(&mut sim, &a).expect("steps");
        let got = deployed.set_measured(0, &measured(&want)).expect("takes the states").clone();
        assert_eq!(fingerprint(&got), fingerprint(&want), "step {t}");
    }
}

#[test]
fn bad_measured_states_are_errors_naming_the_robot() {
    let cfg = scenario("smoke-all");
    let mut v = VecArena::new(cfg, 1, 0, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("builds");
    let mut states = measured(v.output());
    let few = v.set_measured(0, &states[1..]).unwrap_err().to_string();
    assert!(few.contains(&format!("{} measured states given for the {} robots", states.len() - 1, states.len())), "{few}");
    states[1].theta = f32::NAN;
    let nan = v.set_measured(0, &states).unwrap_err().to_string();
    assert!(nan.contains("measured state of catcher_1 is not finite"), "{nan}");
    assert!(v.set_measured(3, &states).unwrap_err().to_string().contains("env 3 out of range"));
}

#[test]
fn first_env_replays_one_env_of_a_batch_alone() {
    // Env 3 of a 5-env arena, and a 1-env arena with first_env = 3, given env 3's actions:
    // the same steps bit for bit, through an auto-reset.
    let mut cfg = scenario("smoke-all");
    cfg.episode.max_steps = 40;
    let opts = |first_env| VecArenaOptions { threads: Some(1), first_env, ..Default::default() };
    let mut batch = VecArena::new(cfg.clone(), 5, 9, opts(0)).expect("builds");
    let mut alone = VecArena::new(cfg.clone(), 1, 9, opts(3)).expect("builds");
    let row = |out: &StepOutput, e: usize| -> Vec<u32> {
        let one = |k: &corral_sim::output::KindBuffers| {
            let (n, g) = (k.state.len() / out.envs, k.grid.len() / out.envs);
            let state = k.state[e * n..(e + 1) * n].iter().map(|x| x.to_bits());
            state.chain(k.grid[e * g..(e + 1) * g].iter().map(|&c| u32::from(c))).collect::<Vec<_>>()
        };
        out.kinds.iter().flat_map(one).chain([out.episode_step[e], out.episode_done[e] as u32]).collect()
    };
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
    assert_eq!(row(batch.output(), 3), row(alone.output(), 0));
    assert_ne!(row(batch.output(), 2), row(alone.output(), 0), "another env is another episode");
    for t in 0..90 {
        let a = random_actions(&cfg, 5, &mut rng);
        let mine: [Vec<f32>; 4] = RobotKind::ALL.map(|k| {
            let per = cfg.robots.count(k) * k.act_dim();
            a[k as usize][3 * per..4 * per].to_vec()
        });
        let b = step(&mut batch, &a).expect("steps");
        let o = step(&mut alone, &mine).expect("steps");
        assert_eq!(row(&b, 3), row(&o, 0), "step {t}");
    }
}
