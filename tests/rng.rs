//! The lane generators against rand_xoshiro: `LaneStreams` must yield, lane by lane, the
//! numbers of the `Xoshiro256PlusPlus` stream it was set from — whatever the other lanes
//! hold, after any number of draws before the hand-off, and when a lane is re-set mid-run
//! (a new episode in that lane) while the others go on.

use proptest::prelude::*;
use rand_core::Rng;
use rsem::real::Real;
use rsem::rng::{stream, LaneStreams, Purpose};

const L: usize = 16;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn lane_streams_yield_the_rand_xoshiro_numbers(
        seeds in proptest::collection::vec(any::<u64>(), L),
        index in any::<u64>(),
        skips in proptest::collection::vec(0usize..8, L),
        reset_lane in 0usize..L,
        reset_at in 1usize..50,
    ) {
        let mut scalar: Vec<_> = seeds.iter().map(|&s| stream(s, Purpose::Train, index)).collect();
        for (rng, &k) in scalar.iter_mut().zip(&skips) {
            for _ in 0..k {
                rng.next_u64();
            }
        }
        let mut lanes = LaneStreams::<L>::default();
        for (l, rng) in scalar.iter().enumerate() {
            lanes.set(l, rng);
        }
        for step in 0..100 {
            if step == reset_at {
                let mut fresh = stream(seeds[reset_lane], Purpose::Test, index ^ 1);
                fresh.next_u64();
                lanes.set(reset_lane, &fresh);
                scalar[reset_lane] = fresh;
            }
            let got = lanes.next_u64();
            for l in 0..L {
                prop_assert_eq!(got[l], scalar[l].next_u64(), "lane {} step {}", l, step);
            }
        }
    }
}

/// f32's uniform from 64 bits goes through i32 (a vector conversion on every x86 level):
/// the same value as the u64 → f32 conversion for every one of the 2^24 values it can see.
#[test]
fn f32_unit_from_bits_is_the_u64_conversion() {
    for hi in 0u64..1 << 24 {
        let bits = hi << 40 | 0x00ab_cdef_1234;
        let expect = (bits >> 40) as f32 * (1.0 / (1u32 << 24) as f32);
        assert_eq!(
            <f32 as Real>::unit_from_bits(bits).to_bits(),
            expect.to_bits(),
            "{hi}"
        );
    }
}
