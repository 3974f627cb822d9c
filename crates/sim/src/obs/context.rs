//! What the sensors read of one arena's state: the scenario, the robots, the movers, the step.

use crate::events::ObserverAssignment;
use crate::geometry::P2;
use crate::robot::RobotSet;
use crate::scenario::ScenarioConfig;

/// What the sensors read of one arena's state after a reset or step.
#[derive(Clone, Copy)]
pub struct ObsContext<'a> {
    /// The scenario.
    pub cfg: &'a ScenarioConfig,
    /// The robots.
    pub robots: &'a RobotSet,
    /// Moving obstacles: `(position m, velocity m/s, radius m)`.
    pub movers: &'a [(P2, P2, f32)],
    /// Decision steps since the reset.
    pub step: u32,
    /// Which runner each observer follows (marks the `assigned` field of its runner entries).
    pub assignment: &'a ObserverAssignment,
}

impl ObsContext<'_> {
    /// The length positions are divided by: `max(width, height)` in m.
    pub(crate) fn size(&self) -> f32 {
        self.cfg.arena.width.max(self.cfg.arena.height)
    }
}
