//! Corral simulation core: scenarios, the heterogeneous arena on rapier2d, rewards,
//! metrics and batched parallel stepping.
//!
//! ```no_run
//! use corral_sim::{ScenarioConfig, VecArena, VecArenaOptions, RobotKind};
//! let cfg = ScenarioConfig::from_file("scenarios/paper-sim.toml")?;
//! let mut envs = VecArena::new(cfg, 64, 7, VecArenaOptions::default())?;
//! let actions = RobotKind::ALL.map(|k| vec![0.0f32; 64 * envs.config().robots.count(k) * k.act_dim()]);
//! let out = envs.step(actions.each_ref().map(|a| a.as_slice()))?;
//! println!("catcher rewards: {:?}", out.kind(RobotKind::Catcher).reward);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod arena;
pub mod bench;
pub mod control;
pub mod error;
pub mod fields;
pub mod events;
pub mod geometry;
pub mod kind;
pub mod kinematics;
pub mod memory;
pub mod metrics;
pub mod obs;
pub mod output;
pub mod rewards;
pub mod rng;
pub mod robot;
pub mod scenario;
#[doc(hidden)]
pub mod testing;
pub mod units;
pub mod vec_arena;

pub use arena::{Arena, Layout, Measured};
pub use robot::{ObserverIdx, Robot, RobotId, RobotSet, RunnerIdx};
pub use error::SimError;
pub use kind::{RobotKind, Team};
pub use metrics::Metric;
pub use obs::ObsSpec;
pub use output::{StepOutput, STATE_DIM, STATE_FIELDS};
pub use rewards::RewardTerm;
pub use scenario::{ScenarioConfig, ScenarioError};
pub use vec_arena::{AutoReset, VecArena, VecArenaOptions};
