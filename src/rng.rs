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

/// L Xoshiro256++ generators in SoA form, stepped together: lane l yields exactly the
/// numbers rand_xoshiro's [`Stream`] would from the state it was [`LaneStreams::set`]
/// from (the same algorithm, word for word; `tests/rng.rs` checks it against rand_xoshiro).
/// The lane loops stepped one scalar generator per lane (a dependent chain of ~10 integer
/// operations each, 16 per pack step); here each operation covers all lanes at once.
#[derive(Clone, Debug)]
pub struct LaneStreams<const L: usize> {
    s: [[u64; L]; 4],
}

impl<const L: usize> Default for LaneStreams<L> {
    fn default() -> Self {
        LaneStreams { s: [[0; L]; 4] }
    }
}

impl<const L: usize> LaneStreams<L> {
    /// Lane l continues from `stream`'s current state (e.g. after its reset draws).
    pub fn set(&mut self, l: usize, stream: &Stream) {
        let b = stream.state();
        for i in 0..4 {
            let mut w = [0u8; 8];
            w.copy_from_slice(&b[8 * i..8 * i + 8]);
            self.s[i][l] = u64::from_le_bytes(w);
        }
    }

    /// The next u64 of every lane.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    pub fn next_u64(&mut self) -> [u64; L] {
        let [s0, s1, s2, s3] = &mut self.s;
        let mut out = [0u64; L];
        for l in 0..L {
            out[l] = s0[l]
                .wrapping_add(s3[l])
                .rotate_left(23)
                .wrapping_add(s0[l]);
            let t = s1[l] << 17;
            s2[l] ^= s0[l];
            s3[l] ^= s1[l];
            s1[l] ^= s2[l];
            s0[l] ^= s3[l];
            s2[l] ^= t;
            s3[l] = s3[l].rotate_left(45);
        }
        out
    }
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
