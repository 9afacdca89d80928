//! Seeds of the bootstrap streams: every interval of the report draws from its own
//! stream, derived from the user's `--bootstrap-seed` and a stable name of what it
//! resamples, so that each group is resampled independently (stratified bootstrap) and
//! every number is reproducible from the options alone.

use crate::rng::splitmix64;

/// Stable 64-bit FNV-1a hash.
pub fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// A stream named by `tag` (a group label, `label | paired`, `label | fig-quantile`, …):
/// SplitMix64 of the base seed mixed with the tag's FNV-1a hash.
pub fn derive_seed(base: u64, tag: &str) -> u64 {
    splitmix64(base ^ fnv1a(tag))
}

/// A stream named by a group `label` and a statistic `index`, as the learned-vs-exact
/// section numbers its statistics: a SplitMix64 chain over the label's bytes and the
/// index's. Another hash of the name than [`derive_seed`], so that section's intervals
/// are their own streams; kept as it is so that they stay reproducible.
pub fn indexed_seed(base: u64, label: &str, index: u64) -> u64 {
    let mut h = base ^ 0x9e37_79b9_7f4a_7c15;
    for b in label.bytes().chain(index.to_le_bytes()) {
        h = splitmix64(h ^ b as u64);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_are_stable_and_distinct() {
        assert_eq!(fnv1a(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a("a"), 0xaf63_dc4c_8601_ec8c);
        assert_ne!(derive_seed(0, "beta=0"), derive_seed(0, "beta=0.01"));
        assert_ne!(derive_seed(0, "beta=0"), derive_seed(1, "beta=0"));
        assert_eq!(derive_seed(3, "x"), derive_seed(3, "x"));
        assert_ne!(indexed_seed(0, "beta=0", 0), indexed_seed(0, "beta=0", 1));
    }

    #[test]
    fn derive_seed_is_splitmix_of_the_hash() {
        // SplitMix64 written out: every interval of a report depends on this function.
        let mut z = 5 ^ fnv1a("beta=0");
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        assert_eq!(derive_seed(5, "beta=0"), z ^ (z >> 31));
    }
}
