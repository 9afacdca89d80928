//! Test runs of trained agents.
//!
//! After training, every agent plays `test_episodes` episodes under each test model, with
//! actions sampled from π_θ (or greedy). Test episode e of an agent draws from the stream
//! (seed, test, e), whatever β and whatever model: the same seed meets the same initial
//! states under every β and every model, so comparisons across them are paired.

use crate::cartpole::{LanePhysics, Physics};
use crate::em::rollout;
use crate::policy::{self, Layout};
use crate::rng::{stream, Purpose, Stream};

/// Episode lengths (= returns) of the test runs of a pack of agents under one model.
/// `params[l]` is lane l's flat parameter vector; `seeds[l]` its seed. Returns
/// `[lane][episode]` and the number of real transitions.
pub fn test_pack<const L: usize>(
    hidden: usize,
    params: &[Vec<f64>],
    seeds: &[u64],
    model: &Physics,
    episodes: u32,
    max_steps: u32,
    greedy: bool,
) -> (Vec<Vec<u32>>, u64) {
    assert!(!params.is_empty() && params.len() <= L && params.len() == seeds.len());
    let pick = |l: usize| l.min(params.len() - 1);
    let lanes: [Vec<f64>; L] = std::array::from_fn(|l| params[pick(l)].clone());
    let packed = policy::pack::<f32, L>(&lanes);
    let lay = Layout::new(hidden);
    let phys = LanePhysics::<f32>::new(model);
    let mut pre = vec![[0.0f32; L]; hidden];
    let mut out = vec![Vec::with_capacity(episodes as usize); params.len()];
    let mut steps = 0u64;
    for e in 0..episodes as u64 {
        let mut rngs: [Stream; L] =
            std::array::from_fn(|l| stream(seeds[pick(l)], Purpose::Test, e));
        let (len, _) = rollout(
            lay, &packed, &phys, max_steps, &mut rngs, greedy, &mut pre, None,
        );
        for (l, o) in out.iter_mut().enumerate() {
            o.push(len[l]);
            steps += len[l] as u64;
        }
    }
    (out, steps)
}
