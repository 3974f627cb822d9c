//! What `deploy` and the stand-in `fleet` say to each other and to robots over Zenoh.
//!
//! Key expressions (`<id>` = deployment id, `<name>` = agent name such as `catcher_0`, the
//! PettingZoo names of the simulator):
//! - `corral/v1/<id>/robot/<name>/pose`: a robot's measured pose (motion capture, UWB or
//!   odometry), JSON [`Pose`]: `{"x", "y", "z"?, "theta"?, "vx"?, "vy"?, "vz"?}` in m, rad
//!   and m/s, world frame of the scenario (x east, y north, origin at the arena's corner).
//!   Missing velocities are estimated from consecutive poses.
//! - `corral/v1/<id>/robot/<name>/cmd_vel`: the velocity command, JSON [`CmdVel`]:
//!   `{"v", "omega"}` (m/s, rad/s; differential drive) or `{"vx", "vy", "vz"}` (m/s, world
//!   frame; observers), published at the command rate.
//! - with `deploy --ros2`: `<prefix><name>/cmd_vel`, a `geometry_msgs/msg/Twist` in CDR
//!   (little-endian, with the 4-byte encapsulation header): the key under which
//!   `zenoh-bridge-ros2dds` publishes a ROS 2 topic `/<name>/cmd_vel` (its default mapping:
//!   the topic name without the leading slash, `<prefix>` its `--namespace`). Differential
//!   drive fills `linear.x` and `angular.z`, observers `linear.{x, y, z}` (world frame).

use serde::{Deserialize, Serialize};

/// The key of robot `name`'s `topic` under deployment `id`: `corral/v1/<id>/robot/<name>/<topic>`.
pub fn robot_key(id: &str, name: &str, topic: &str) -> String {
    crate::net::key(id, &format!("robot/{name}/{topic}"))
}

/// A measured pose.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    pub x: f32,
    pub y: f32,
    #[serde(default)]
    pub z: f32,
    #[serde(default)]
    pub theta: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vx: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vy: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vz: Option<f32>,
}

impl Pose {
    /// Parses a pose payload; the error names what is wrong.
    pub fn parse(bytes: &[u8]) -> Result<Self, String> {
        let p: Pose = serde_json::from_slice(bytes).map_err(|e| format!("not a pose ({e})"))?;
        let finite = [p.x, p.y, p.z, p.theta].iter().all(|v| v.is_finite())
            && [p.vx, p.vy, p.vz].iter().all(|v| v.is_none_or(f32::is_finite));
        if !finite {
            return Err("pose has a value that is not finite".into());
        }
        Ok(p)
    }
}

/// A velocity command.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CmdVel {
    /// Differential drive: forward speed m/s and turn rate rad/s.
    Twist { v: f32, omega: f32 },
    /// Omnidirectional velocity m/s (world frame).
    Velocity { vx: f32, vy: f32, vz: f32 },
}

impl CmdVel {
    /// The zero command of a robot of that drive.
    pub fn zero(ground: bool) -> Self {
        if ground {
            CmdVel::Twist { v: 0.0, omega: 0.0 }
        } else {
            CmdVel::Velocity { vx: 0.0, vy: 0.0, vz: 0.0 }
        }
    }

    /// `geometry_msgs/msg/Twist` as CDR (little-endian encapsulation).
    pub fn to_ros2_cdr(&self) -> Vec<u8> {
        let (linear, angular) = match *self {
            CmdVel::Twist { v, omega } => ([v, 0.0, 0.0], [0.0, 0.0, omega]),
            CmdVel::Velocity { vx, vy, vz } => ([vx, vy, vz], [0.0; 3]),
        };
        let msg = Ros2Twist {
            linear: Vector3 { x: linear[0].into(), y: linear[1].into(), z: linear[2].into() },
            angular: Vector3 { x: angular[0].into(), y: angular[1].into(), z: angular[2].into() },
        };
        cdr::serialize::<_, _, cdr::CdrLe>(&msg, cdr::Infinite).expect("a Twist always serialises")
    }
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Serialize, Deserialize, Debug, PartialEq)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Serialize, Deserialize, Debug, PartialEq)]
pub struct Ros2Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_parse_with_optional_fields_and_bad_ones_are_named() {
        let p = Pose::parse(br#"{"x": 1.5, "y": 2.0, "theta": 0.5}"#).unwrap();
        assert_eq!((p.x, p.y, p.z, p.theta, p.vx), (1.5, 2.0, 0.0, 0.5, None));
        assert!(Pose::parse(br#"{"x": 1.5}"#).unwrap_err().contains("missing field `y`"));
        assert!(Pose::parse(br#"{"x": 1, "y": 2, "yaw": 3}"#).unwrap_err().contains("unknown field `yaw`"));
        assert!(Pose::parse(b"\xff").unwrap_err().starts_with("not a pose"));
    }

    #[test]
    fn a_twist_is_the_cdr_a_ros2_decoder_reads() {
        let bytes = CmdVel::Twist { v: 0.5, omega: -1.25 }.to_ros2_cdr();
        // Encapsulation header (CDR little-endian), then six float64 at 8-byte alignment.
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(bytes.len(), 4 + 6 * 8);
        assert_eq!(f64::from_le_bytes(bytes[4..12].try_into().unwrap()), 0.5);
        assert_eq!(f64::from_le_bytes(bytes[44..52].try_into().unwrap()), -1.25);
        let back: Ros2Twist = cdr::deserialize(&bytes).unwrap();
        assert_eq!(back.angular.z, -1.25);
        let json = serde_json::to_string(&CmdVel::Velocity { vx: 1.0, vy: 0.0, vz: -0.5 }).unwrap();
        assert_eq!(json, r#"{"vx":1.0,"vy":0.0,"vz":-0.5}"#);
    }
}
