//! Ground robots never pass through walls, obstacles or each other; observers fly over.

use corral_sim::geometry::{dist, Obstacle};
use corral_sim::RobotKind::*;

use super::*;

/// Penetration tolerated from the contact solver, in m.
const SLOP: f32 = 0.02;

fn min_gap_while_driving(arena: &mut Arena, steps: usize, action: [&[f32]; 4], gap: impl Fn(&Arena) -> f32) -> f32 {
    let mut worst = f32::INFINITY;
    for _ in 0..steps {
        drive(arena, 1, action);
        worst = worst.min(gap(arena));
    }
    worst
}

#[test]
fn catcher_cannot_pass_through_obstacle() {
    let cfg = config([1, 0, 0, 0], "");
    for obstacle in [
        Obstacle::Box { center: [10.0, 10.0], half: [0.5, 2.0], angle: 0.0 },
        Obstacle::Box { center: [10.0, 10.0], half: [0.5, 2.0], angle: 0.3 },
        Obstacle::Disc { center: [10.0, 10.0], radius: 0.5 },
    ] {
        // NOTE: frictionless contacts let a robot slide along a tilted face and round it;
        // only the square-on box must stop it for good.
        let square_on = matches!(obstacle, Obstacle::Box { angle, .. } if angle == 0.0);
        let mut arena = Scene::new().with(Catcher, at(4.0, 10.0, 0.0)).obstacle(obstacle).build(&cfg);
        let worst = min_gap_while_driving(&mut arena, 100, [&[1.0, 0.0], &[], &[], &[]], |a| {
            let c = a.robots().of(Catcher)[0];
            obstacle.signed_distance(c.pos) - c.radius
        });
        assert!(worst > -SLOP, "catcher penetrated {obstacle:?} by {}", -worst);
        if square_on {
            assert!(arena.robots().of(Catcher)[0].pos[0] < 10.0, "catcher ended up behind the obstacle");
        }
    }
}

#[test]
fn catcher_cannot_pass_through_wall() {
    let cfg = config([1, 0, 0, 0], "");
    for theta in [0.0f32, 1.2, 2.5, -2.0] {
        let mut arena = Scene::new().with(Catcher, at(10.0, 10.0, theta)).build(&cfg);
        let worst = min_gap_while_driving(&mut arena, 100, [&[1.0, 0.0], &[], &[], &[]], |a| {
            let c = a.robots().of(Catcher)[0];
            corral_sim::geometry::wall_gap(c.pos, c.radius, 20.0, 20.0)
        });
        assert!(worst > -SLOP, "heading {theta}: catcher penetrated the wall by {}", -worst);
    }
}

#[test]
fn catcher_cannot_pass_through_another_robot() {
    let cfg = config([2, 0, 0, 1], "");
    let mut arena = Scene::new()
        .with(Catcher, at(4.0, 10.0, 0.0))
        .with(Catcher, at(16.0, 10.0, std::f32::consts::PI))
        .with(Runner, at(10.0, 10.0, 1.0))
        .build(&cfg);
    let worst = min_gap_while_driving(&mut arena, 100, [&[1.0, 0.0], &[], &[], &[0.0, 0.0]], |a| {
        let r = a.robots().all();
        let mut g = f32::INFINITY;
        for i in 0..r.len() {
            for j in i + 1..r.len() {
                g = g.min(dist(r[i].pos, r[j].pos) - r[i].radius - r[j].radius);
            }
        }
        g
    });
    assert!(worst > -SLOP, "robots overlapped by {}", -worst);
}

#[test]
fn robots_spinning_and_driving_randomly_never_overlap_anything() {
    use rand::{RngExt, SeedableRng};
    let cfg = ScenarioConfig::from_file(crate::repo_path("scenarios/smoke-all.toml")).expect("loads");
    let mut arena = Arena::new(std::sync::Arc::new(cfg.clone()));
    arena.reset(corral_sim::rng::episode_rngs(3, 0, 0), 0).expect("reset");
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
    for _ in 0..300 {
        let acts: Vec<Vec<f32>> = RobotKind::ALL
            .iter()
            .map(|&k| (0..cfg.robots.count(k) * k.act_dim()).map(|_| rng.random_range(-3.0..3.0)).collect())
            .collect();
        arena.step([&acts[0], &acts[1], &acts[2], &acts[3]]);
        for r in arena.robots().all().iter().filter(|r| r.kind.is_ground()) {
            let wall = corral_sim::geometry::wall_gap(r.pos, r.radius, 20.0, 20.0);
            assert!(wall > -SLOP, "{} in wall by {}", r.kind, -wall);
            for o in arena.obstacles() {
                let g = o.signed_distance(r.pos) - r.radius;
                assert!(g > -SLOP, "{} in obstacle by {}", r.kind, -g);
            }
            for m in arena.movers() {
                let g = dist(r.pos, m.0) - r.radius - m.2;
                assert!(g > -SLOP, "{} in moving obstacle by {}", r.kind, -g);
            }
        }
    }
}

#[test]
fn observers_fly_over_obstacles() {
    let cfg = config([0, 1, 0, 0], "");
    let wall = Obstacle::Box { center: [10.0, 10.0], half: [0.5, 5.0], angle: 0.0 };
    let mut arena = Scene::new().with(Observer, up(4.0, 10.0, 5.0)).obstacle(wall).build(&cfg);
    drive(&mut arena, 30, [&[], &[1.0, 0.0, 0.0], &[], &[]]);
    let o = arena.robots().of(Observer)[0];
    assert!(o.pos[0] > 15.0, "observer was stopped by a ground obstacle at x = {}", o.pos[0]);
}

#[test]
fn moving_obstacle_keeps_constant_speed_and_bounces_off_walls() {
    let cfg = config([1, 0, 0, 0], "[arena.moving_obstacles]\ncount = 1\nspeed = 2.0\n");
    let mut arena = Scene::new().with(Catcher, at(2.0, 2.0, 0.0)).mover(15.0, 10.0, 0.0).build(&cfg);
    let mut turned = false;
    for _ in 0..60 {
        drive(&mut arena, 1, IDLE);
        let m = arena.movers()[0];
        let speed = m.1[0].hypot(m.1[1]);
        assert!((speed - 2.0).abs() < 0.05, "speed {speed}");
        assert!(m.0[0] + m.2 <= 20.0 + SLOP, "mover left the arena: {:?}", m.0);
        turned |= m.1[0] < 0.0;
    }
    assert!(turned, "the mover never bounced back from the +x wall");
}
