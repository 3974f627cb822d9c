//! Seeded random streams: every draw of an episode comes from `(seed, env, episode)`.

use rand_pcg::Pcg64Mcg;

/// The random generator used throughout the simulator.
pub type SimRng = Pcg64Mcg;

/// SplitMix64 finaliser: a bijective, well-mixing hash of one `u64`.
const fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Salt of the sensing stream (see [`EpisodeRngs::sensing`]).
const SENSING_STREAM: u64 = 0x5E45_1A6E_C033_5001;

/// Mixed key of `(seed, env, episode)`.
fn episode_key(seed: u64, env: u64, episode: u64) -> u64 {
    let a = mix64(seed);
    let b = mix64(a ^ mix64(env.wrapping_add(0x5151_5151)));
    mix64(b ^ mix64(episode.wrapping_add(0xA5A5_A5A5_0000)))
}

/// A generator seeded from a mixed key.
fn from_key(c: u64) -> SimRng {
    let state = (u128::from(c) << 64) | u128::from(mix64(c ^ 0x0123_4567_89AB_CDEF));
    Pcg64Mcg::new(state | 1)
}

/// The layout-and-dynamics generator of episode `episode` of env `env` under base seed
/// `seed` (the [`EpisodeRngs::dynamics`] stream).
///
/// NOTE: this and [`episode_rngs`] are the only constructors of simulation randomness; the
/// streams depend on nothing else (not the thread count, not the other envs), which is what
/// makes episodes reproducible whatever the parallelism.
pub fn episode_rng(seed: u64, env: u64, episode: u64) -> SimRng {
    from_key(episode_key(seed, env, episode))
}

/// The independent random streams of one episode.
#[derive(Clone, Debug)]
pub struct EpisodeRngs {
    /// Layout sampling at reset, then action noise: everything that moves bodies.
    pub dynamics: SimRng,
    /// Sensor, localisation and communication noise: observations only, so switching
    /// observations (or their noise) on or off leaves the dynamics untouched.
    pub sensing: SimRng,
}

/// The streams of episode `episode` of env `env` under base seed `seed`.
pub fn episode_rngs(seed: u64, env: u64, episode: u64) -> EpisodeRngs {
    let key = episode_key(seed, env, episode);
    EpisodeRngs { dynamics: from_key(key), sensing: from_key(mix64(key ^ SENSING_STREAM)) }
}

/// One standard-normal draw (Box–Muller) from `rng`.
pub fn standard_normal(rng: &mut SimRng) -> f32 {
    use rand::RngExt;
    let u1: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
    let u2: f32 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_differ_by_env_and_episode_and_repeat_by_seed() {
        let draw = |s, e, k| episode_rng(s, e, k).random::<u64>();
        assert_eq!(draw(1, 2, 3), draw(1, 2, 3));
        assert_ne!(draw(1, 2, 3), draw(1, 3, 2));
        assert_ne!(draw(1, 2, 3), draw(2, 2, 3));
        assert_ne!(draw(1, 2, 3), draw(1, 2, 4));
    }

    #[test]
    fn sensing_stream_differs_from_dynamics_stream() {
        let mut r = episode_rngs(1, 2, 3);
        assert_eq!(r.dynamics.random::<u64>(), episode_rng(1, 2, 3).random::<u64>());
        assert_ne!(episode_rngs(1, 2, 3).dynamics.random::<u64>(), r.sensing.random::<u64>());
    }
}
