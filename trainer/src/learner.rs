//! The seam between the training loop and the algorithms: what one algorithm's learner does
//! (its update, validation, variables and optimizers), the metrics it reports, and the one
//! place a learner is built from an [`Algorithm`]. Each algorithm is a module ([`crate::lmp`],
//! [`crate::tacorl`], [`crate::cql_her`]) exporting its learner and, from the same
//! constructors, the networks it acts with ([`crate::policy`]); a new algorithm is one module
//! and one arm here.

use std::collections::BTreeMap;

use tch::nn::VarStore;
use tch::{Device, Tensor};

use crate::config::{Algorithm, TrainConfig};
use crate::cql_her::CqlHerLearner;
use crate::lmp::LmpLearner;
use crate::loader::{Batch, BatchKind};
use crate::models::ObsDims;
use crate::optim::Adam;
use crate::tacorl::TacoRlLearner;

/// Named scalars of one step or validation pass.
pub type Metrics = BTreeMap<String, f64>;

/// One algorithm's networks, optimizers and update.
pub trait Learner {
    fn algorithm(&self) -> Algorithm;
    fn batch_kind(&self) -> BatchKind;
    /// One update from `batches` (`data.accumulate_batches` micro-batches of equal size):
    /// the gradient of their mean, one step per optimizer, metrics averaged over them.
    /// `epoch` = samples seen / samples per pass (for the BC warm start).
    fn step(&mut self, batches: &[Batch], epoch: f64) -> Metrics;
    /// Losses on a held-out batch, no update, no dropout.
    fn validate(&self, batch: &Batch) -> Metrics;
    fn var_store(&self) -> &VarStore;
    fn var_store_mut(&mut self) -> &mut VarStore;
    fn optimizers(&mut self) -> Vec<&mut Adam>;
}

/// Variables whose names start with `prefix`, sorted by name (a stable order for optimizers
/// and target copies).
pub fn sorted_params(vs: &VarStore, prefix: &str) -> Vec<Tensor> {
    let mut vars: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .filter(|(n, _)| n.starts_with(prefix))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars.into_iter().map(|(_, t)| t).collect()
}

/// Parameters per top-level module (the first name component), for reports and tests.
pub fn parameter_counts(vs: &VarStore) -> BTreeMap<String, i64> {
    let mut out = BTreeMap::new();
    for (name, t) in vs.variables() {
        let module = name.split('.').next().unwrap_or("").to_owned();
        *out.entry(module).or_insert(0) += t.numel() as i64;
    }
    out
}

/// The metric that stands for "the loss" of each algorithm in reports.
pub fn main_loss(algorithm: Algorithm) -> &'static str {
    match algorithm {
        Algorithm::Lmp => "loss",
        Algorithm::Tacorl | Algorithm::CqlHer => "q1_bellman",
    }
}

pub fn build_learner(
    algorithm: Algorithm,
    cfg: &TrainConfig,
    dims: &ObsDims,
    device: Device,
) -> Box<dyn Learner> {
    match algorithm {
        Algorithm::Lmp => Box::new(LmpLearner::new(cfg, dims, device)),
        Algorithm::Tacorl => Box::new(TacoRlLearner::new(cfg, dims, device)),
        Algorithm::CqlHer => Box::new(CqlHerLearner::new(cfg, dims, device)),
    }
}

/// The mean of each metric over `list` (micro-batches, log intervals, validation batches).
pub fn mean_metrics(list: &[Metrics]) -> Metrics {
    let mut sum: Metrics = BTreeMap::new();
    for m in list {
        for (k, v) in m {
            *sum.entry(k.clone()).or_insert(0.0) += v;
        }
    }
    let n = list.len().max(1) as f64;
    sum.into_iter().map(|(k, v)| (k, v / n)).collect()
}
