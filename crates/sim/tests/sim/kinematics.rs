//! Kinematics per robot kind: differential drive and omnidirectional 3D.

use corral_sim::RobotKind::*;

use super::*;

#[test]
fn straight_command_for_one_second_moves_max_speed_metres() {
    let cfg = config([1, 0, 1, 1], "");
    let mut arena = Scene::new()
        .with(Catcher, at(5.0, 5.0, 0.0))
        .with(Communication, at(5.0, 10.0, std::f32::consts::FRAC_PI_2))
        .with(Runner, at(5.0, 15.0, std::f32::consts::PI))
        .build(&cfg);
    drive(&mut arena, 10, [&[1.0, 0.0], &[0.0; 3], &[1.0, 0.0], &[0.5, 0.0]]);
    let [c] = arena.robots().of(Catcher) else { panic!() };
    let [m] = arena.robots().of(Communication) else { panic!() };
    let [r] = arena.robots().of(Runner) else { panic!() };
    assert!((c.pos[0] - 7.0).abs() < 1e-4 && (c.pos[1] - 5.0).abs() < 1e-4, "catcher at {:?}", c.pos);
    assert!((m.pos[1] - 11.8).abs() < 1e-4 && (m.pos[0] - 5.0).abs() < 1e-4, "comm at {:?}", m.pos);
    assert!((r.pos[0] - 3.9).abs() < 1e-4, "runner at half speed: {:?}", r.pos);
    assert!((c.vel[0] - 2.0).abs() < 1e-3, "velocity is reported: {:?}", c.vel);
}

#[test]
fn turn_command_turns_at_max_turn_rate() {
    let cfg = config([1, 0, 0, 0], "[robots.catcher]\nmax_turn_rate = 1.0\n");
    let mut arena = Scene::new().with(Catcher, at(10.0, 10.0, 0.0)).build(&cfg);
    drive(&mut arena, 10, [&[0.0, 1.0], &[], &[], &[]]);
    let c = arena.robots().of(Catcher)[0];
    assert!((c.theta - 1.0).abs() < 1e-5, "heading {}", c.theta);
    assert!((c.pos[0] - 10.0).abs() < 1e-5 && (c.pos[1] - 10.0).abs() < 1e-5, "turning in place moved it");
    drive(&mut arena, 10, [&[0.0, -0.5], &[], &[], &[]]);
    assert!((arena.robots().of(Catcher)[0].theta - 0.5).abs() < 1e-5);
}

#[test]
fn driving_while_turning_follows_an_arc() {
    let cfg = config([1, 0, 0, 0], "[robots.catcher]\nmax_turn_rate = 1.0\n");
    let mut arena = Scene::new().with(Catcher, at(10.0, 5.0, 0.0)).build(&cfg);
    // v = 2 m/s, ω = 1 rad/s: a circle of radius 2 m; after π s the robot is 4 m up.
    let steps = (std::f32::consts::PI / 0.1).round() as usize;
    drive(&mut arena, steps, [&[1.0, 1.0], &[], &[], &[]]);
    let c = arena.robots().of(Catcher)[0];
    assert!((c.pos[1] - 9.0).abs() < 0.05 && (c.pos[0] - 10.0).abs() < 0.1, "arc end {:?}", c.pos);
}

#[test]
fn actions_outside_unit_range_are_clamped() {
    let cfg = config([1, 0, 0, 0], "");
    let mut arena = Scene::new().with(Catcher, at(5.0, 10.0, 0.0)).build(&cfg);
    drive(&mut arena, 10, [&[50.0, 0.0], &[], &[], &[]]);
    assert!((arena.robots().of(Catcher)[0].pos[0] - 7.0).abs() < 1e-4);
}

#[test]
fn observer_moves_in_three_dimensions_within_altitude_bounds() {
    let cfg = config([0, 1, 0, 0], "[robots.observer]\nmax_speed = 2.0\nmax_climb_rate = 1.0\nmin_altitude = 3.0\nmax_altitude = 6.0\n");
    let mut arena = Scene::new().with(Observer, up(5.0, 5.0, 4.0)).build(&cfg);
    drive(&mut arena, 10, [&[], &[1.0, -0.5, 1.0], &[], &[]]);
    let o = arena.robots().of(Observer)[0];
    // (1, -0.5) x 2 m/s has norm 2.24 m/s: clamped to 2 m/s along the same direction.
    let k = 2.0 / 1.25f32.sqrt();
    assert!((o.pos[0] - (5.0 + k)).abs() < 1e-4 && (o.pos[1] - (5.0 - 0.5 * k)).abs() < 1e-4, "{:?}", o.pos);
    assert!((o.z - 5.0).abs() < 1e-4, "climbed 1 m: {}", o.z);
    drive(&mut arena, 30, [&[], &[0.0, 0.0, 1.0], &[], &[]]);
    assert_eq!(arena.robots().of(Observer)[0].z, 6.0, "capped at max altitude");
    drive(&mut arena, 100, [&[], &[0.0, 0.0, -1.0], &[], &[]]);
    assert_eq!(arena.robots().of(Observer)[0].z, 3.0, "floored at min altitude");
}

#[test]
fn observers_keep_apart() {
    let cfg = config([0, 2, 0, 0], "");
    let mut arena = Scene::new().with(Observer, up(5.0, 10.0, 5.0)).with(Observer, up(15.0, 10.0, 5.0)).build(&cfg);
    drive(&mut arena, 40, [&[], &[0.0; 3], &[], &[]]);
    let cfg_actions = [vec![], vec![1.0, 0.0, 0.0, -1.0, 0.0, 0.0], vec![], vec![]];
    for _ in 0..40 {
        arena.step([&cfg_actions[0], &cfg_actions[1], &cfg_actions[2], &cfg_actions[3]]);
        let [a, b] = arena.robots().of(Observer) else { panic!() };
        let d = ((a.pos[0] - b.pos[0]).powi(2) + (a.pos[1] - b.pos[1]).powi(2) + (a.z - b.z).powi(2)).sqrt();
        assert!(d >= a.radius + b.radius - 1e-4, "observers overlap: {d}");
    }
}
