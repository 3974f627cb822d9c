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

/// The generator of episode `episode` of env `env` under base seed `seed`.
///
/// NOTE: this is the only constructor of simulation randomness; the stream depends on
/// nothing else (not the thread count, not the other envs), which is what makes episodes
/// reproducible whatever the parallelism.
pub fn episode_rng(seed: u64, env: u64, episode: u64) -> SimRng {
    let a = mix64(seed);
    let b = mix64(a ^ mix64(env.wrapping_add(0x5151_5151)));
    let c = mix64(b ^ mix64(episode.wrapping_add(0xA5A5_A5A5_0000)));
    let state = (u128::from(c) << 64) | u128::from(mix64(c ^ 0x0123_4567_89AB_CDEF));
    Pcg64Mcg::new(state | 1)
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
}
