//! The setup check: a tiny regression network trained for a few steps, saved as a checkpoint
//! and reloaded. It proves that libtorch links, computes gradients and round-trips
//! safetensors on this machine; `taco demo` runs it and the test suite asserts on it.

use std::path::Path;

use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointMeta};

/// What one smoke run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct SmokeReport {
    pub steps: u64,
    pub first_loss: f64,
    pub last_loss: f64,
    pub checkpoint: Checkpoint,
    /// Every variable and the network output were bit-identical after reloading.
    pub reload_identical: bool,
    pub variables: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum SmokeError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// The smoke network: 4 → 16 → 1 with tanh.
pub fn network(p: &nn::Path<'_>) -> impl Module + use<> {
    nn::seq()
        .add(nn::linear(p / "l1", 4, 16, Default::default()))
        .add_fn(|x| x.tanh())
        .add(nn::linear(p / "l2", 16, 1, Default::default()))
}

/// Trains the smoke network to regress `y = sum(x)` for `steps` Adam steps, calling
/// `on_step(step, loss)` after each, then saves it under `dir` and reloads it.
pub fn run(
    steps: u64,
    dir: &Path,
    mut on_step: impl FnMut(u64, f64),
) -> Result<SmokeReport, SmokeError> {
    tch::manual_seed(7);
    let device = Device::Cpu;
    let vs = nn::VarStore::new(device);
    let model = network(&vs.root());
    let mut opt = nn::Adam::default().build(&vs, 1e-2)?;

    let x = Tensor::randn([256, 4], (Kind::Float, device));
    let y = x.sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
    let loss_of = |m: &dyn Module| (m.forward(&x) - &y).pow_tensor_scalar(2).mean(Kind::Float);
    let first_loss = tch::no_grad(|| loss_of(&model)).double_value(&[]);
    for step in 1..=steps {
        let loss = loss_of(&model);
        opt.backward_step(&loss);
        on_step(step, loss.double_value(&[]));
    }
    let last_loss = tch::no_grad(|| loss_of(&model)).double_value(&[]);

    let meta = CheckpointMeta {
        id: format!("smoke-{steps:06}"),
        model: "smoke".into(),
        step: steps,
        config: serde_json::json!({ "layers": [4, 16, 1], "activation": "tanh", "lr": 1e-2 }),
        metrics: serde_json::json!({ "first_loss": first_loss, "last_loss": last_loss }),
        saved_ns: taco_proto::now_ns(),
        dataset: None,
        observation: None,
        action: None,
        init_from: None,
        selection: None,
    };
    let checkpoint = Checkpoint::save(dir, &vs, meta)?;

    let mut reloaded_vs = nn::VarStore::new(device);
    let reloaded = network(&reloaded_vs.root());
    Checkpoint::open(dir, &checkpoint.meta.id)?.load_into(&mut reloaded_vs)?;
    let original = vs.variables();
    let copy = reloaded_vs.variables();
    let same_vars = original.len() == copy.len()
        && original
            .iter()
            .all(|(name, t)| copy.get(name).is_some_and(|c| c.equal(t)));
    let same_output = tch::no_grad(|| reloaded.forward(&x).equal(&model.forward(&x)));

    Ok(SmokeReport {
        steps,
        first_loss,
        last_loss,
        checkpoint,
        reload_identical: same_vars && same_output,
        variables: original.len(),
    })
}
