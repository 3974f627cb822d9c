//! Robot kinds and teams: the closed set of robot types an arena holds.

use corral_sensors::Category;

/// The four robot kinds of the catching task (paper Table II).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RobotKind {
    /// Ground robot that catches runners (differential drive).
    Catcher = 0,
    /// Flying robot that keeps runners in view (omnidirectional 3D, cannot catch).
    Observer = 1,
    /// Ground robot that keeps the team within communication range (differential drive).
    Communication = 2,
    /// Ground robot that escapes (differential drive, trained by self-play).
    Runner = 3,
}

/// The two sides of the game.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Team {
    /// Catchers, observers and communication robots.
    Catching = 0,
    /// Runners.
    Runner = 1,
}

impl Team {
    /// Both teams in index order.
    pub const ALL: [Team; 2] = [Team::Catching, Team::Runner];

    /// Snake-case team name.
    pub const fn name(self) -> &'static str {
        match self {
            Team::Catching => "catching",
            Team::Runner => "runner",
        }
    }
}

impl RobotKind {
    /// Number of kinds.
    pub const COUNT: usize = 4;
    /// All kinds in buffer order (robots of an arena are stored in this order).
    pub const ALL: [RobotKind; 4] = [
        RobotKind::Catcher,
        RobotKind::Observer,
        RobotKind::Communication,
        RobotKind::Runner,
    ];

    /// Kind name as used in scenario files and Python dict keys.
    pub const fn name(self) -> &'static str {
        match self {
            RobotKind::Catcher => "catcher",
            RobotKind::Observer => "observer",
            RobotKind::Communication => "communication",
            RobotKind::Runner => "runner",
        }
    }

    /// Prefix of PettingZoo agent names (`catcher_0`, `observer_1`, `comm_0`, `runner_1`).
    pub const fn agent_prefix(self) -> &'static str {
        match self {
            RobotKind::Catcher => "catcher",
            RobotKind::Observer => "observer",
            RobotKind::Communication => "comm",
            RobotKind::Runner => "runner",
        }
    }

    /// Action dimension: `[v, ω]` for differential drive, `[vx, vy, vz]` for observers.
    pub const fn act_dim(self) -> usize {
        match self {
            RobotKind::Observer => 3,
            _ => 2,
        }
    }

    /// Whether the kind drives on the ground (and collides with obstacles).
    pub const fn is_ground(self) -> bool {
        !matches!(self, RobotKind::Observer)
    }

    /// The team the kind plays for.
    pub const fn team(self) -> Team {
        match self {
            RobotKind::Runner => Team::Runner,
            _ => Team::Catching,
        }
    }

    /// Grid-sensor category the kind is drawn as.
    pub const fn category(self) -> Category {
        match self {
            RobotKind::Catcher => Category::Catcher,
            RobotKind::Observer => Category::Observer,
            RobotKind::Communication => Category::Communication,
            RobotKind::Runner => Category::Runner,
        }
    }

    /// Looks a kind up by its name or agent prefix.
    pub fn from_name(name: &str) -> Option<RobotKind> {
        RobotKind::ALL
            .into_iter()
            .find(|k| k.name() == name || k.agent_prefix() == name)
    }
}

impl std::fmt::Display for RobotKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
