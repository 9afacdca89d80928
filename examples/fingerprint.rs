//! Fingerprint of what the trainer computes: train and test a few packs of the paper
//! protocol and print one hash of every episode length and every final parameter bit.
//!
//! Why: optimisations of the hot loops must not change a single bit of the dataset. Run this
//! before and after a change (`cargo run --release --example fingerprint`) and compare; the
//! test suite pins the same property piecewise (eq. 8 bit test, pack independence,
//! dispatch equivalence), this is the end-to-end check on the real workload.

use rsem::config::RunConfig;
use rsem::em::{train_pack, Agent};
use rsem::evaluate::test_pack;

fn main() {
    let agents: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(48);
    let cfg = RunConfig::default();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |v: u64| {
        h ^= v;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    };
    let mut steps = 0u64;
    let all: Vec<Agent> = (0..agents as u64)
        .map(|i| Agent { seed: i / 3, beta: [-0.01, 0.0, 0.01][(i % 3) as usize] })
        .collect();
    for chunk in all.chunks(16) {
        let outs = train_pack::<16>(&cfg, chunk);
        for o in &outs {
            o.lengths.iter().for_each(|&v| eat(v as u64));
            o.params.iter().for_each(|p| eat(p.to_bits()));
            steps += o.env_steps;
        }
        let params: Vec<Vec<f64>> = outs.iter().map(|o| o.params.clone()).collect();
        let seeds: Vec<u64> = chunk.iter().map(|a| a.seed).collect();
        let (lens, s) = test_pack::<16>(16, &params, &seeds, &cfg.test_models[0], 500, 200, false);
        lens.iter().flatten().for_each(|&v| eat(v as u64));
        steps += s;
    }
    println!("agents {agents} env_steps {steps} fingerprint {h:016x}");
}
