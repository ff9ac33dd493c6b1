//! Gradient accumulation (`data.accumulate_batches`): an update over N micro-batches of B is
//! the update over one batch of N·B (LMP, where nothing in the update is random once dropout
//! is off), one micro-batch is the plain update, and every optimizer of TACO-RL and CQL+HER
//! steps once per update however many micro-batches it spans.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use taco_trainer::config::{Algorithm, TrainConfig};
use taco_trainer::learner::{Learner, build_learner, sorted_params};
use taco_trainer::loader::Batch;
use taco_trainer::models::ObsDims;
use taco_trainer::optim::Adam;
use tch::{Device, Kind, Tensor};

const DIMS: ObsDims = ObsDims {
    robot_obs: 15,
    scene_obs: 24,
};

fn config(sets: &[&str]) -> TrainConfig {
    let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
    TrainConfig::resolve("state", None, &sets).unwrap()
}

/// Actions as the loader gives them: continuous in [−1, 1], gripper ±1.
fn actions(lead: &[i64]) -> Tensor {
    let mut shape = lead.to_vec();
    shape.push(6);
    let continuous = Tensor::rand(shape.as_slice(), (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    shape.pop();
    shape.push(1);
    let gripper = Tensor::randint(2, shape.as_slice(), (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    Tensor::cat(&[continuous, gripper], -1)
}

/// A state batch of `b` samples with `t` frames each (windows, or s and s' when t = 2 and
/// `transitions`), with goals and rewards when `goals`.
fn batch(b: i64, t: i64, transitions: bool, goals: bool) -> Batch {
    let state = |lead: &[i64], d: i64| {
        let mut shape = lead.to_vec();
        shape.push(d);
        Tensor::randn(shape.as_slice(), (Kind::Float, Device::Cpu))
    };
    let lead = [b, t];
    Batch {
        obs: vec![state(&lead, DIMS.robot_obs), state(&lead, DIMS.scene_obs)],
        actions: if transitions {
            actions(&[b])
        } else {
            actions(&lead)
        },
        goal: goals.then(|| vec![state(&[b], DIMS.robot_obs), state(&[b], DIMS.scene_obs)]),
        reward: goals.then(|| Tensor::randint(2, [b], (Kind::Float, Device::Cpu))),
        size: b as usize,
        frames: Vec::new(),
        lens: vec![t as usize; b as usize],
        goal_frames: Vec::new(),
    }
}

/// libtorch's random generator is process-global: the tests here take turns.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn learner(algorithm: Algorithm, cfg: &TrainConfig) -> Box<dyn Learner> {
    tch::manual_seed(0);
    build_learner(algorithm, cfg, &DIMS, Device::Cpu)
}

/// Every variable with its gradient, sorted by name.
fn state(l: &dyn Learner) -> Vec<(String, Tensor, Tensor)> {
    let mut v: Vec<(String, Tensor, Tensor)> = l
        .var_store()
        .variables()
        .into_iter()
        .map(|(n, t)| {
            let g = t.grad();
            (n, t, g)
        })
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn lmp_two_micro_batches_are_one_batch_of_both() {
    let _serial = serial();
    // No dropout: nothing in the LMP update is random but the data.
    let cfg = config(&["model.transformer.dropout=0.0", "data.accumulate_batches=2"]);
    tch::manual_seed(7);
    let big = batch(16, 16, false, false);
    let halves = big.chunks(2);
    assert_eq!((halves.len(), halves[1].size), (2, 8));
    assert!(halves[1].actions.equal(&big.actions.narrow(0, 8, 8)));
    // Each learner starts from seed 0, so both draw the same posterior noise: [8, 16] twice
    // is the same stream as [16, 16] once (libtorch fills normals in blocks of 16).
    let mut one = learner(Algorithm::Lmp, &cfg);
    let m1 = one.step(std::slice::from_ref(&big), 0.0);
    let mut two = learner(Algorithm::Lmp, &cfg);
    let m2 = two.step(&halves, 0.0);
    // The micro-batches' mean loss is the big batch's.
    assert!((m1["loss"] - m2["loss"]).abs() < 1e-4 * m1["loss"].abs().max(1.0));
    let (a, b) = (state(one.as_ref()), state(two.as_ref()));
    let mut compared = 0;
    for ((name, p1, g1), (_, p2, g2)) in a.iter().zip(&b) {
        // The accumulated gradient is the mean's, not the sum's (Adam's first step would
        // hide a constant factor).
        let scale = g1.abs().max().double_value(&[]).max(1e-6);
        let dg = (g1 - g2).abs().max().double_value(&[]);
        assert!(
            dg <= 1e-4 * scale,
            "{name}: gradients differ by {dg} (scale {scale})"
        );
        let dp = (p1 - p2).abs().max().double_value(&[]);
        assert!(dp < 1e-5, "{name}: parameters differ by {dp}");
        compared += 1;
    }
    assert!(compared > 10);
}

#[test]
fn lmp_one_micro_batch_is_the_plain_update() {
    let _serial = serial();
    let cfg = config(&["model.transformer.dropout=0.0"]);
    assert_eq!(cfg.data.accumulate_batches, 1, "the default");
    tch::manual_seed(8);
    let b = batch(8, 16, false, false);
    let mut stepped = learner(Algorithm::Lmp, &cfg);
    stepped.step(std::slice::from_ref(&b), 0.0);
    // The update as written before accumulation: loss, backward, Adam.
    tch::manual_seed(0);
    let plain = taco_trainer::lmp::LmpLearner::new(&cfg, &DIMS, Device::Cpu);
    let mut opt = Adam::new("lmp", sorted_params(&plain.vs, ""), cfg.lmp.lr);
    let loss = plain.model.losses(&b.obs, &b.actions, &cfg, true).total;
    opt.zero_grad();
    loss.backward();
    opt.step();
    let vars = plain.vs.variables();
    for (name, p, _) in state(stepped.as_ref()) {
        assert!(
            p.equal(&vars[&name]),
            "{name} differs from the plain update"
        );
    }
}

#[test]
fn cql_updates_step_each_optimizer_once_per_update() {
    let _serial = serial();
    for (algorithm, t, transitions) in
        [(Algorithm::Tacorl, 16, false), (Algorithm::CqlHer, 2, true)]
    {
        for bc in [true, false] {
            let cfg = config(&["data.accumulate_batches=3"]);
            tch::manual_seed(9);
            let micro: Vec<Batch> = (0..3).map(|_| batch(8, t, transitions, true)).collect();
            let mut l = learner(algorithm, &cfg);
            let epoch = if bc { 0.0 } else { 1e9 };
            let m = l.step(&micro, epoch);
            for (k, v) in &m {
                assert!(v.is_finite(), "{algorithm:?}: {k} = {v}");
            }
            assert_eq!(m["bc"], f64::from(u8::from(bc)));
            for opt in l.optimizers() {
                assert_eq!(
                    opt.steps, 1,
                    "{algorithm:?}: {} stepped {}×",
                    opt.name, opt.steps
                );
            }
        }
    }
}
