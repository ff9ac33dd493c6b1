//! Weights start as PyTorch's defaults, as in the authors' code: every `nn.Linear` and
//! `nn.Conv2d` weight U(±1/√fan_in) (`kaiming_uniform_(a=√5)`), not tch's default, which is
//! √6 ≈ 2.45× wider and saturates the posterior's tanh at init. The layers the reference
//! initialises otherwise (attention in-projection: Xavier; the prior's heads and the critics'
//! outputs: U(±1e-3); the RNN: U(±1/√hidden); embeddings, norms) are left out.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use tch::nn::VarStore;

use taco_trainer::config::TrainConfig;
use taco_trainer::models::{Lmp, ObsDims};

const DIMS: ObsDims = ObsDims {
    robot_obs: 15,
    scene_obs: 24,
};

const OTHERWISE: [&str; 7] = [
    "in_proj",
    "fc_mean",
    "fc_log_std",
    ".out.",
    "rnn.",
    "position_embeddings",
    "norm",
];

#[test]
fn linear_and_conv_weights_start_as_pytorch_defaults() {
    let cfg = TrainConfig::paper();
    let vs = VarStore::new(tch::Device::Cpu);
    let _ = Lmp::new(&vs.root(), &cfg, &DIMS);
    let mut checked = 0;
    for (name, t) in vs.variables() {
        let size = t.size();
        if !name.ends_with(".weight")
            || size.len() < 2
            || OTHERWISE.iter().any(|o| name.contains(o))
        {
            continue;
        }
        let fan_in: i64 = size[1..].iter().product();
        let bound = 1.0 / (fan_in as f64).sqrt();
        let max = t.abs().max().double_value(&[]);
        assert!(
            max <= bound * (1.0 + 1e-6),
            "{name} {size:?}: max |w| {max} > 1/√fan_in {bound}"
        );
        if t.numel() >= 1000 {
            // A uniform over ±bound reaches close to it, and its std is bound/√3.
            assert!(max > 0.95 * bound, "{name}: max |w| {max} ≪ {bound}");
            let std = t.std(true).double_value(&[]);
            let want = bound / 3f64.sqrt();
            assert!(
                (std / want - 1.0).abs() < 0.1,
                "{name}: std {std}, want {want}"
            );
        }
        checked += 1;
    }
    // The vision encoder's 3 convolutions and 2 linears, the goal encoder, the posterior's
    // FFNs, out-projections and heads, the prior's trunk, the decoder's heads.
    assert!(checked >= 15, "only {checked} layers checked");
}
