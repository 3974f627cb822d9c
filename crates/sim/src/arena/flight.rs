//! Flyers (observers): omnidirectional motion inside the airspace, kept apart from each other.

use crate::kinematics::{Airspace, Command};
use crate::robot::Robot;

/// Moves every flyer by its command for `dt` s, then pushes overlapping flyers apart.
pub(super) fn fly(space: &Airspace, dt: f32, flyers: &mut [Robot], commands: &[Command]) {
    for (r, c) in flyers.iter_mut().zip(commands) {
        let vel = match *c {
            Command::Velocity(v) => v,
            Command::Stop | Command::Twist(_) => [0.0; 3],
        };
        r.vel = space.fly(&mut r.pos, &mut r.z, r.radius, vel, dt);
    }
    separate(space, flyers);
}

/// Pushes each overlapping pair apart along the line joining their centres (3D).
///
/// NOTE: pairwise separation in index order keeps the result deterministic.
fn separate(space: &Airspace, flyers: &mut [Robot]) {
    let n = flyers.len();
    for i in 0..n {
        for j in i + 1..n {
            let (a, b) = (flyers[i], flyers[j]);
            let d = [b.pos[0] - a.pos[0], b.pos[1] - a.pos[1], b.z - a.z];
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let min = a.radius + b.radius;
            if len < min {
                let u = if len > 1e-6 { [d[0] / len, d[1] / len, d[2] / len] } else { [1.0, 0.0, 0.0] };
                let push = 0.5 * (min - len);
                for (k, sign) in [(i, -1.0f32), (j, 1.0)] {
                    let r = &mut flyers[k];
                    let s = sign * push;
                    space.place(&mut r.pos, &mut r.z, r.radius, [s * u[0], s * u[1], s * u[2]]);
                }
            }
        }
    }
}
