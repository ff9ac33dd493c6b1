//! The `paper` preset's parameter count per module equals what the reference architecture
//! implies (`tacorl-reference.md` §1.2, §1.5; one 128² rgb_static camera, plan 16, embedding
//! 32), with the arithmetic written out here.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use tch::nn::VarStore;

use taco_trainer::config::TrainConfig;
use taco_trainer::learner::parameter_counts;
use taco_trainer::models::{Lmp, ObsDims};
use taco_trainer::tacorl::TacoRlLearner;

/// Linear layer: weights + biases.
fn linear(i: i64, o: i64) -> i64 {
    i * o + o
}

/// Convolution k×k: weights + biases.
fn conv(i: i64, o: i64, k: i64) -> i64 {
    i * o * k * k + o
}

const DIMS: ObsDims = ObsDims {
    robot_obs: 15,
    scene_obs: 24,
};

/// LMPVisionEncoder: 3→32 k8, 32→64 k4, 64→64 k3, the soft-argmax temperature, 128→256→32.
fn vision() -> i64 {
    conv(3, 32, 8) + conv(32, 64, 4) + conv(64, 64, 3) + 1 + linear(2 * 64, 256) + linear(256, 32)
}

/// VisualGoalEncoder: 32→256→256→32.
fn goal() -> i64 {
    linear(32, 256) + linear(256, 256) + linear(256, 32)
}

/// MLP prior/actor: 3 × (Linear 256, SiLU) from 32 + 32 inputs, mean and log-std heads → 16.
fn prior() -> i64 {
    linear(64, 256) + 2 * linear(256, 256) + 2 * linear(256, 16)
}

#[test]
fn lmp_matches_the_reference_architecture() {
    let cfg = TrainConfig::paper();
    let vs = VarStore::new(tch::Device::Cpu);
    let _ = Lmp::new(&vs.root(), &cfg, &DIMS);
    let counts = parameter_counts(&vs);

    assert_eq!(vision(), 117_185);
    assert_eq!(counts["perceptual"], vision());

    assert_eq!(goal(), 82_464);
    assert_eq!(counts["goal_encoder"], goal());

    // Transformer, d_model 32 (divisible by 8 heads): per layer the in-projection 32→96, the
    // out-projection 32→32, the FFN 32→2048→32 and two LayerNorms (weight + bias of 32).
    let layer =
        linear(32, 96) + linear(32, 32) + linear(32, 2048) + linear(2048, 32) + 2 * (32 + 32);
    assert_eq!(layer, 137_504);
    // Learned positions 16×32, 2 layers, Linear 32→4096, mean and std heads 4096→16.
    let recognition = 16 * 32 + 2 * layer + linear(32, 4096) + 2 * linear(4096, 16);
    assert_eq!(recognition, 541_792);
    assert_eq!(counts["plan_recognition"], recognition);

    assert_eq!(prior(), 156_448);
    assert_eq!(counts["plan_proposal"], prior());

    // ReLU RNN, 2 layers × 2048, input plan 16 + embedding 32 = 48: per layer W_ih, W_hh and
    // two bias vectors; then mean / log-scale / logit heads 2048 → 6·10 and the gripper 2048→2.
    let rnn = (2048 * 48 + 2048 * 2048 + 2 * 2048) + (2048 * 2048 + 2048 * 2048 + 2 * 2048);
    assert_eq!(rnn, 12_689_408);
    let decoder = rnn + 3 * linear(2048, 60) + linear(2048, 2);
    assert_eq!(decoder, 13_062_326);
    assert_eq!(counts["action_decoder"], decoder);

    let total: i64 = counts.values().sum();
    assert_eq!(total, 13_960_215);
    assert_eq!(counts.len(), 5, "{counts:?}");
}

#[test]
fn tacorl_adds_the_actor_and_critics() {
    let cfg = TrainConfig::paper();
    let learner = TacoRlLearner::new(&cfg, &DIMS, tch::Device::Cpu);
    let counts = parameter_counts(&learner.vs);
    // Actor: its own copy of the encoder and goal encoder, and the prior's MLP.
    assert_eq!(counts["actor"], vision() + goal() + prior());
    // Each critic: a fresh encoder, a goal encoder, and 3 × 256 SiLU layers on 32 + 32 + 16
    // inputs with a scalar head.
    let critic = vision() + goal() + linear(80, 256) + 2 * linear(256, 256) + linear(256, 1);
    assert_eq!(critic, 352_226);
    for q in ["q1", "q2", "target_q1", "target_q2"] {
        assert_eq!(counts[q], critic, "{q}");
    }
    // The entropy and Lagrange temperatures.
    assert_eq!(counts["log_alpha"], 1);
    assert_eq!(counts["log_alpha_prime"], 1);
}
