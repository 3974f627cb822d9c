//! Episode metrics: equilibrium success, follow, coverage, collisions, moving obstacles.

use corral_sim::metrics::Metric;
use corral_sim::RobotKind::*;

use super::*;

fn metric(arena: &Arena, m: Metric) -> f32 {
    let mut out = [0.0; Metric::COUNT];
    arena.metrics().write(arena.config(), &mut out);
    out[m as usize]
}

const EQ: &str = "[metrics]\nequilibrium_steps = 20\nrunner_still_distance = 0.3\ncatcher_near_distance = 1.5\n[episode]\ncatch_radius = 1.2\n";

#[test]
fn equilibrium_success_after_twenty_still_steps_near_the_runner() {
    let cfg = config([2, 0, 0, 1], EQ);
    // Catchers pressed against a resting runner: 0.05 m gaps, within L2 = 0.5 m of it.
    let mut arena = Scene::new()
        .with(Catcher, at(8.95, 10.0, 0.0))
        .with(Catcher, at(11.05, 10.0, 0.0))
        .with(Runner, at(10.0, 10.0, 0.0))
        .build(&cfg);
    drive(&mut arena, 19, IDLE);
    assert!(!arena.metrics().success(), "success before the 20-step window is full");
    drive(&mut arena, 1, IDLE);
    assert!(arena.metrics().success(), "still runner with both catchers near for 20 steps");
    assert_eq!(metric(&arena, Metric::SuccessStep), 20.0);
    assert_eq!(metric(&arena, Metric::CatchSteps), 20.0);
}

#[test]
fn no_equilibrium_when_the_runner_keeps_moving() {
    let cfg = config([1, 0, 0, 1], EQ);
    let mut arena = Scene::new().with(Catcher, at(2.0, 10.0, 0.0)).with(Runner, at(3.05, 10.0, 0.0)).build(&cfg);
    // Runner and catcher drive side by side: the catcher stays near but the runner moves 2 m/s.
    for _ in 0..60 {
        drive(&mut arena, 1, [&[1.0, 0.0], &[], &[], &[1.0, 0.0]]);
        if arena.robots().of(Runner)[0].pos[0] > 17.0 {
            break;
        }
    }
    assert!(!arena.metrics().success());
    assert!(metric(&arena, Metric::SuccessStep).is_nan());
}

#[test]
fn no_equilibrium_when_a_catcher_is_far() {
    let cfg = config([2, 0, 0, 1], EQ);
    let mut arena = Scene::new()
        .with(Catcher, at(8.95, 10.0, 0.0))
        .with(Catcher, at(15.0, 10.0, 0.0))
        .with(Runner, at(10.0, 10.0, 0.0))
        .build(&cfg);
    drive(&mut arena, 40, IDLE);
    assert!(!arena.metrics().success());
}

#[test]
fn end_on_success_terminates_the_episode() {
    let cfg = config([1, 0, 0, 1], &format!("{EQ}end_on_success = true\n"));
    let mut arena = Scene::new().with(Catcher, at(8.95, 10.0, 0.0)).with(Runner, at(10.0, 10.0, 0.0)).build(&cfg);
    drive(&mut arena, 19, IDLE);
    assert!(!arena.terminated());
    drive(&mut arena, 1, IDLE);
    assert!(arena.terminated() && !arena.truncated());
}

#[test]
fn observer_follow_and_comm_coverage_fractions() {
    let cfg = config([1, 1, 1, 1], "[metrics]\nfollow_radius = 3.0\n[comms]\nrange = 6.0\n");
    let mut arena = Scene::new()
        .with(Catcher, at(10.0, 5.0, 0.0))
        .with(Observer, up(2.0, 15.0, 5.0))
        .with(Communication, at(10.0, 10.0, 0.0))
        .with(Runner, at(4.0, 15.0, 0.0))
        .build(&cfg);
    // Observer 2 m from its runner: follows. Catcher 5 m and observer 9.4 m from the comm robot.
    drive(&mut arena, 10, IDLE);
    assert_eq!(metric(&arena, Metric::ObserverFollow), 1.0);
    assert_eq!(metric(&arena, Metric::ObserverFollowSuccess), 1.0);
    assert_eq!(metric(&arena, Metric::CommCoverage), 0.0, "the observer is out of range");
}

#[test]
fn collisions_count_contact_onsets_not_contact_steps() {
    let cfg = config([2, 0, 0, 0], "");
    let mut arena = Scene::new().with(Catcher, at(5.0, 5.0, 0.0)).with(Catcher, at(6.05, 5.0, 0.0)).build(&cfg);
    drive(&mut arena, 10, IDLE);
    assert_eq!(metric(&arena, Metric::RobotCollisions), 1.0);
}

#[test]
fn moving_obstacle_approach_without_contact_is_avoided() {
    let cfg = config([1, 0, 0, 0], "[arena.moving_obstacles]\ncount = 1\nspeed = 1.0\nradius = 0.5\n[metrics]\napproach_radius = 2.5\n");
    // The mover passes 2 m beside a resting catcher: one approach, no contact.
    let mut arena = Scene::new().with(Catcher, at(10.0, 7.0, 0.0)).mover(3.0, 10.0, 0.0).build(&cfg);
    drive(&mut arena, 120, IDLE);
    assert_eq!(metric(&arena, Metric::MovingObstacleApproaches), 1.0);
    assert_eq!(metric(&arena, Metric::MovingObstacleContacts), 0.0);
}

#[test]
fn metrics_without_comm_robots_or_observers_are_nan() {
    let cfg = config([1, 0, 0, 1], "");
    let mut arena = Scene::new().with(Catcher, at(5.0, 5.0, 0.0)).with(Runner, at(15.0, 15.0, 0.0)).build(&cfg);
    drive(&mut arena, 3, IDLE);
    assert!(metric(&arena, Metric::CommCoverage).is_nan());
    assert!(metric(&arena, Metric::ObserverFollow).is_nan());
    assert_eq!(metric(&arena, Metric::EpisodeLength), 3.0);
}
