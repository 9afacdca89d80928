//! Random streams derived from (seed, purpose, index).
//!
//! A run never shares a generator with another run, another thread or another purpose.
//! Every episode draws from its *own* Xoshiro256++ stream, keyed by the run's seed, what
//! the randomness is for, and the episode's index. Two consequences the rest of the crate
//! relies on:
//! - same seed ⇒ same initial weights and same test initial states for every β (paired
//!   comparisons across β);
//! - a lane's random numbers do not depend on what else shares its SIMD pack, nor on how
//!   long the other lanes' episodes last, so a pack's results equal each agent run alone.

use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

pub use rand_xoshiro::Xoshiro256PlusPlus as Stream;

/// What a stream's numbers are used for. The discriminant is part of the key, so never
/// renumber these (it would change every dataset).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Purpose {
    PolicyInit = 1,
    Train = 2,
    Test = 3,
    /// Initial weights of the learned baseline V_φ ([`crate::critic`]).
    CriticInit = 4,
    /// An environment's own randomness (risky_chain's fall draws), one stream per episode:
    /// training episode i uses index i, test episode e under test model m uses
    /// `1<<63 | m<<32 | e` (disjoint from every training index), see [`crate::env`].
    /// Cart-pole draws nothing from it (its reset state comes from the episode's
    /// `Train`/`Test` stream, as before).
    Env = 5,
}

/// SplitMix64 finaliser: a bijective mixer with full avalanche.
#[inline]
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The stream for `(seed, purpose, index)`: 256 bits of state from a SplitMix64 chain over
/// the key (the seeding recommended by Xoshiro's authors).
pub fn stream(seed: u64, purpose: Purpose, index: u64) -> Xoshiro256PlusPlus {
    let mut k = splitmix64(seed ^ 0x5253_454D_0000_0000);
    k = splitmix64(k ^ purpose as u64);
    k = splitmix64(k ^ index);
    let mut bytes = [0u8; 32];
    let mut z = k;
    for chunk in bytes.chunks_exact_mut(8) {
        z = splitmix64(z);
        chunk.copy_from_slice(&z.to_le_bytes());
    }
    Xoshiro256PlusPlus::from_seed(bytes)
}

/// Uniform f64 in [0, 1) with 53 random bits.
#[inline]
pub fn unit_f64(rng: &mut Xoshiro256PlusPlus) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Uniform f64 in [lo, hi).
#[inline]
pub fn uniform_f64(rng: &mut Xoshiro256PlusPlus, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * unit_f64(rng)
}
