//! Robots of one arena: their live state, and the set that holds them addressed by typed
//! handles (a robot id is not a runner index).

use std::ops::{Index, IndexMut, Range};

use crate::geometry::P2;
use crate::kind::RobotKind;
use crate::kinematics::Drive;
use crate::scenario::ScenarioConfig;

/// Live state of one robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Robot {
    /// Kind of robot.
    pub kind: RobotKind,
    /// Body radius in m.
    pub radius: f32,
    /// Position in m.
    pub pos: P2,
    /// Altitude in m (0 for ground robots).
    pub z: f32,
    /// Heading in rad, in `(-π, π]` (0 for observers, which have none).
    pub theta: f32,
    /// Velocity over the last decision step in m/s: `(vx, vy, vz)`.
    pub vel: [f32; 3],
    /// Kinematics and speed limits this episode.
    pub drive: Drive,
    /// Whether the robot is still in play (caught runners may be removed).
    pub alive: bool,
}

impl Robot {
    /// Max linear speed this episode in m/s (scenario speed × the episode's speed scale).
    #[inline]
    pub fn max_speed(&self) -> f32 {
        self.drive.max_speed()
    }
}

/// Index of a robot among all robots of an arena (buffer order: [`RobotKind::ALL`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RobotId(pub usize);

/// Index of a runner among the runners of an arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RunnerIdx(pub usize);

/// Index of an observer among the observers of an arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ObserverIdx(pub usize);

/// The robots of one arena, stored kind after kind in [`RobotKind::ALL`] order.
#[derive(Clone, Debug)]
pub struct RobotSet {
    robots: Vec<Robot>,
    /// `starts[k]..starts[k + 1]` are the robots of kind `k`.
    starts: [usize; RobotKind::COUNT + 1],
}

impl RobotSet {
    /// The scenario's robots, at the origin, with the scenario's speeds.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let mut starts = [0; RobotKind::COUNT + 1];
        for (i, kind) in RobotKind::ALL.into_iter().enumerate() {
            starts[i + 1] = starts[i] + cfg.robots.count(kind);
        }
        let robots = RobotKind::ALL
            .into_iter()
            .flat_map(|kind| {
                let r = Robot {
                    kind,
                    radius: cfg.robots.radius(kind),
                    pos: [0.0; 2],
                    z: 0.0,
                    theta: 0.0,
                    vel: [0.0; 3],
                    drive: Drive::new(cfg, kind, 1.0),
                    alive: true,
                };
                std::iter::repeat_n(r, cfg.robots.count(kind))
            })
            .collect();
        Self { robots, starts }
    }

    /// Number of robots.
    #[inline]
    pub fn len(&self) -> usize {
        self.robots.len()
    }

    /// Whether the set is empty.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.robots.is_empty()
    }

    /// All robots, in [`RobotKind::ALL`] order.
    #[inline]
    pub fn all(&self) -> &[Robot] {
        &self.robots
    }

    /// All robots, mutably.
    #[inline]
    pub fn all_mut(&mut self) -> &mut [Robot] {
        &mut self.robots
    }

    /// Global indices of the robots of `kind`.
    #[inline]
    pub fn range(&self, kind: RobotKind) -> Range<usize> {
        self.starts[kind as usize]..self.starts[kind as usize + 1]
    }

    /// Ids of the robots of `kind`, in order.
    #[inline]
    pub fn ids(&self, kind: RobotKind) -> impl ExactSizeIterator<Item = RobotId> + Clone {
        self.range(kind).map(RobotId)
    }

    /// Number of robots of `kind`.
    #[inline]
    pub fn count(&self, kind: RobotKind) -> usize {
        self.range(kind).len()
    }

    /// Robots of one kind.
    #[inline]
    pub fn of(&self, kind: RobotKind) -> &[Robot] {
        &self.robots[self.range(kind)]
    }

    /// Robots of one kind, mutably.
    #[inline]
    pub fn of_mut(&mut self, kind: RobotKind) -> &mut [Robot] {
        let r = self.range(kind);
        &mut self.robots[r]
    }

    /// Robots of the kinds `first..=last` (adjacent in buffer order).
    #[inline]
    pub fn kinds(&self, first: RobotKind, last: RobotKind) -> &[Robot] {
        &self.robots[self.starts[first as usize]..self.starts[last as usize + 1]]
    }

    /// The catchers.
    #[inline]
    pub fn catchers(&self) -> &[Robot] {
        self.of(RobotKind::Catcher)
    }

    /// The observers.
    #[inline]
    pub fn observers(&self) -> &[Robot] {
        self.of(RobotKind::Observer)
    }

    /// The communication robots.
    #[inline]
    pub fn comm_robots(&self) -> &[Robot] {
        self.of(RobotKind::Communication)
    }

    /// The runners.
    #[inline]
    pub fn runners(&self) -> &[Robot] {
        self.of(RobotKind::Runner)
    }

    /// The catching team (catchers, observers, communication robots), in buffer order.
    #[inline]
    pub fn catching_team(&self) -> &[Robot] {
        self.kinds(RobotKind::Catcher, RobotKind::Communication)
    }

    /// Ids of the catching team (catchers, observers, communication robots), in order.
    #[inline]
    pub fn catching_team_ids(&self) -> impl ExactSizeIterator<Item = RobotId> + Clone {
        (self.starts[RobotKind::Catcher as usize]..self.starts[RobotKind::Communication as usize + 1]).map(RobotId)
    }

    /// Runner indices `0..runners`.
    #[inline]
    pub fn runner_indices(&self) -> impl ExactSizeIterator<Item = RunnerIdx> + Clone {
        (0..self.count(RobotKind::Runner)).map(RunnerIdx)
    }

    /// The id of runner `r`.
    #[inline]
    pub fn runner_id(&self, r: RunnerIdx) -> RobotId {
        RobotId(self.starts[RobotKind::Runner as usize] + r.0)
    }

    /// Runner `r`.
    #[inline]
    pub fn runner(&self, r: RunnerIdx) -> &Robot {
        &self.robots[self.runner_id(r).0]
    }

    /// The id of observer `o`.
    #[inline]
    pub fn observer_id(&self, o: ObserverIdx) -> RobotId {
        RobotId(self.starts[RobotKind::Observer as usize] + o.0)
    }

    /// The id of robot `j` of `kind`.
    #[inline]
    pub fn id(&self, kind: RobotKind, j: usize) -> RobotId {
        debug_assert!(j < self.count(kind));
        RobotId(self.starts[kind as usize] + j)
    }
}

impl Index<RobotId> for RobotSet {
    type Output = Robot;
    #[inline]
    fn index(&self, id: RobotId) -> &Robot {
        &self.robots[id.0]
    }
}

impl IndexMut<RobotId> for RobotSet {
    #[inline]
    fn index_mut(&mut self, id: RobotId) -> &mut Robot {
        &mut self.robots[id.0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn typed_handles_address_the_right_robots() {
        let overrides: Vec<(String, toml::Value)> = RobotKind::ALL
            .iter()
            .zip([3i64, 2, 1, 2])
            .map(|(k, n)| (format!("robots.{}.count", k.name()), n.into()))
            .collect();
        let cfg = ScenarioConfig::from_toml_str("", "test", &overrides).unwrap_or_else(|e| panic!("{e}"));
        let set = RobotSet::new(&cfg);
        assert_eq!(set.len(), 8);
        assert_eq!(set.runner_id(RunnerIdx(1)), RobotId(7));
        assert_eq!(set.observer_id(ObserverIdx(0)), RobotId(3));
        assert!(set.runners().iter().all(|r| r.kind == RobotKind::Runner));
        assert_eq!(set.catching_team().len(), 6);
        assert_eq!(set.kinds(RobotKind::Catcher, RobotKind::Observer).len(), 5);
        assert_eq!(set.ids(RobotKind::Communication).collect::<Vec<_>>(), vec![RobotId(5)]);
        assert_eq!(set[set.id(RobotKind::Observer, 1)].kind, RobotKind::Observer);
    }
}
