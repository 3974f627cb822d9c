//! What a batch of arenas costs in memory, checked before anything is allocated.
//!
//! Every size a user controls (envs, robots, grid sides, obstacle counts) ends up here: a
//! batch that cannot fit is an error naming the figure, never an aborted process.

use crate::arena::Arena;
use crate::error::SimError;
use crate::kind::RobotKind;
use crate::output::StepOutput;
use crate::scenario::ScenarioConfig;
pub use crate::units::human_bytes;

/// Heap of one empty arena in bytes: physics pipeline, broad phase, sensor scene, comms.
// NOTE: a generous fit to the heap measured with a byte-counting allocator after reset
// (31-40 kB per arena for the small and paper scenarios, 167 kB for large-50v20; the physics
// buffers grow a little while stepping); crates/sim/tests/memory.rs keeps the batch estimate
// within a factor of the measured heap for every shipped scenario.
const ARENA_BASE_BYTES: u64 = 32 * 1024;
/// Heap per rigid body in bytes (rapier body + collider + broad-phase proxy + sensor shape).
const BODY_BYTES: u64 = 1536;
/// Heap per robot in bytes beyond its body (comms tables, metrics, sensor scratch).
const ROBOT_BYTES: u64 = 1024;

/// Estimated heap of one arena of `cfg` in bytes (physics world, sensor scene, comms,
/// metrics); `None` on overflow.
pub fn arena_bytes(cfg: &ScenarioConfig) -> Option<u64> {
    let robots = cfg.robots.total() as u64;
    let runners = cfg.robots.count(RobotKind::Runner) as u64;
    let obstacles = u64::from(cfg.arena.obstacles.count) + u64::from(cfg.arena.moving_obstacles.count) + 4;
    let bodies = robots.checked_add(obstacles)?;
    // comms keep a (robots x runners) table of known positions and a history per observer.
    let comms = robots.checked_mul(runners)?.checked_mul(64)?;
    (size_of::<Arena>() as u64 + ARENA_BASE_BYTES)
        .checked_add(bodies.checked_mul(BODY_BYTES)?)?
        .checked_add(robots.checked_mul(ROBOT_BYTES)?)?
        .checked_add(comms)
}

/// Bytes a [`crate::VecArena`] of `envs` arenas of `cfg` needs: `(output buffers, arenas)`;
/// `None` when a figure overflows `u64`.
pub fn batch_bytes(cfg: &ScenarioConfig, envs: usize) -> Option<(u64, u64)> {
    Some((StepOutput::bytes_for(cfg, envs)?, arena_bytes(cfg)?.checked_mul(envs as u64)?))
}

/// Memory the OS says is available to a new allocation in bytes (`MemAvailable` of
/// `/proc/meminfo`); `None` where that is unknown.
pub fn available_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    parse_meminfo_available(&text)
}

fn parse_meminfo_available(text: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// Fails with [`SimError::TooLarge`] when `extra_copies` more output batches plus a batch
/// of `envs` arenas of `cfg` need more than `available` bytes (or overflow). `extra_copies`
/// counts output-sized buffers a caller keeps beside the batch (a server's send pool).
pub fn check_fits(cfg: &ScenarioConfig, envs: usize, extra_copies: u64, available: Option<u64>) -> Result<(), SimError> {
    let too_large = |needed: Option<u64>, outputs: Option<u64>| SimError::TooLarge {
        envs,
        needed,
        outputs,
        available,
    };
    let Some((outputs, arenas)) = batch_bytes(cfg, envs) else {
        return Err(too_large(None, None));
    };
    let needed = outputs
        .checked_mul(extra_copies.saturating_add(1))
        .and_then(|o| o.checked_add(arenas));
    match (needed, available) {
        (None, _) => Err(too_large(None, Some(outputs))),
        (Some(n), Some(a)) if n > a => Err(too_large(Some(n), Some(outputs))),
        // NOTE: without a figure from the OS, refuse only what no machine holds (1 TiB).
        (Some(n), None) if n > 1 << 40 => Err(too_large(Some(n), Some(outputs))),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meminfo_available_is_read_in_bytes() {
        let text = "MemTotal:       24000000 kB\nMemFree:  100 kB\nMemAvailable:   20000000 kB\n";
        assert_eq!(parse_meminfo_available(text), Some(20_000_000 * 1024));
        assert_eq!(parse_meminfo_available("MemTotal: 5 kB\n"), None);
    }
}
