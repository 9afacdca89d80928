//! Test runs of trained agents.
//!
//! After training, every agent plays `test_episodes` episodes under each test model, with
//! actions sampled from π_θ (or greedy). Test episode e of an agent draws from the stream
//! (seed, test, e), whatever β and whatever model: the same seed meets the same initial
//! states under every β and every model, so comparisons across them are paired.

use crate::cartpole::{reset_state, Batch, LanePhysics, Physics};
use crate::em::choose_actions;
use crate::policy::{self, Layout};
use crate::rng::{stream, Purpose, Stream};
use crate::simd::{isa_dispatch, Isa};

/// Episode lengths (= returns) of the test runs of a pack of agents under one model.
/// `params[l]` is lane l's flat parameter vector; `seeds[l]` its seed. Returns
/// `[lane][episode]` and the number of real transitions.
/// Runs on the best instruction set of this CPU; the result is the same on every one.
pub fn test_pack<const L: usize>(
    hidden: usize,
    params: &[Vec<f64>],
    seeds: &[u64],
    model: &Physics,
    episodes: u32,
    max_steps: u32,
    greedy: bool,
) -> (Vec<Vec<u32>>, u64) {
    test_pack_on::<L>(
        Isa::selected(),
        &TestSpec {
            hidden,
            params,
            seeds,
            model,
            episodes,
            max_steps,
            greedy,
        },
    )
}

/// The arguments of [`test_pack`], as one value.
#[derive(Clone, Copy, Debug)]
pub struct TestSpec<'a> {
    pub hidden: usize,
    pub params: &'a [Vec<f64>],
    pub seeds: &'a [u64],
    pub model: &'a Physics,
    pub episodes: u32,
    pub max_steps: u32,
    pub greedy: bool,
}

isa_dispatch! {
    /// [`test_pack`] compiled for a given instruction set (bit-identical results on all).
    pub fn test_pack_on<const L: usize>(spec: &TestSpec) -> (Vec<Vec<u32>>, u64) => test_pack_body
}

#[inline(always)]
fn test_pack_body<const L: usize>(spec: &TestSpec) -> (Vec<Vec<u32>>, u64) {
    let TestSpec {
        hidden,
        params,
        seeds,
        model,
        episodes,
        max_steps,
        greedy,
    } = *spec;
    assert!(!params.is_empty() && params.len() <= L && params.len() == seeds.len());
    let pick = |l: usize| l.min(params.len() - 1);
    let lanes: [Vec<f64>; L] = std::array::from_fn(|l| params[pick(l)].clone());
    let packed = policy::pack::<f32, L>(&lanes);
    let lay = Layout::new(hidden);
    let phys = LanePhysics::<f32>::new(model);
    let mut pre = vec![[0.0f32; L]; hidden];
    let n = params.len();
    let mut out = vec![Vec::with_capacity(episodes as usize); n];
    let mut steps = 0u64;
    if episodes == 0 {
        return (out, steps);
    }
    // Lanes run on their own clocks: when a lane's episode ends it starts its agent's next
    // episode at once instead of idling until the pack's longest episode ends (packs in
    // lockstep kept only ~44% of lane-steps busy on the paper grid). Each episode still draws
    // its reset state and then one uniform per step from its own stream (seed, test, e), so
    // the lengths are those of the episode-by-episode loop, whatever shares the pack.
    // Lanes beyond `n` (a partial pack) have nothing to run and stay dead.
    let mut b = Batch::<f32, L>::default();
    let mut rngs: [Stream; L] = std::array::from_fn(|l| stream(seeds[pick(l)], Purpose::Test, 0));
    let mut next_ep = [1u32; L];
    for (l, rng) in rngs.iter_mut().enumerate().take(n) {
        b.reset_lane(l, &reset_state(rng));
    }
    while b.any_alive() {
        let obs = [b.x, b.x_dot, b.theta, b.theta_dot];
        let d = policy::forward(lay, &packed, &obs, &mut pre);
        let right = choose_actions(&d, &mut rngs, greedy);
        let was_alive = b.alive;
        steps += b.step(&right, &phys, max_steps) as u64;
        for l in 0..n {
            if was_alive[l] && !b.alive[l] {
                out[l].push(b.steps[l]);
                if next_ep[l] < episodes {
                    rngs[l] = stream(seeds[l], Purpose::Test, next_ep[l] as u64);
                    b.reset_lane(l, &reset_state(&mut rngs[l]));
                    next_ep[l] += 1;
                }
            }
        }
    }
    (out, steps)
}
