//! The Play-LMP update: posterior over the window, prior from its first and last frame,
//! balanced KL, decoder likelihood of the window's actions (the goal frame's action dropped),
//! one Adam over everything, on the mean loss of the update's micro-batches.

use std::collections::BTreeMap;

use tch::Device;
use tch::nn::VarStore;

use crate::config::{Algorithm, TrainConfig};
use crate::learner::{Learner, Metrics, mean_metrics, sorted_params};
use crate::loader::{Batch, BatchKind};
use crate::models::{Lmp, ObsDims};
use crate::optim::Adam;

#[derive(Debug)]
pub struct LmpLearner {
    pub vs: VarStore,
    pub model: Lmp,
    opt: Adam,
    cfg: TrainConfig,
}

impl LmpLearner {
    pub fn new(cfg: &TrainConfig, dims: &ObsDims, device: Device) -> Self {
        let vs = VarStore::new(device);
        let model = Lmp::new(&vs.root(), cfg, dims);
        let opt = Adam::new("lmp", sorted_params(&vs, ""), cfg.lmp.lr);
        Self {
            vs,
            model,
            opt,
            cfg: cfg.clone(),
        }
    }
}

/// The loss of `batch` and its parts as metrics.
fn losses(model: &Lmp, cfg: &TrainConfig, batch: &Batch, train: bool) -> (tch::Tensor, Metrics) {
    let l = model.losses(&batch.obs, &batch.actions, cfg, train);
    let m = BTreeMap::from([
        ("loss".to_owned(), l.total.double_value(&[])),
        ("kl".to_owned(), l.kl.double_value(&[])),
        ("action_nll".to_owned(), l.action_nll.double_value(&[])),
        ("gripper_ce".to_owned(), l.gripper_ce.double_value(&[])),
    ]);
    (l.total, m)
}

impl Learner for LmpLearner {
    fn algorithm(&self) -> Algorithm {
        Algorithm::Lmp
    }

    fn batch_kind(&self) -> BatchKind {
        BatchKind::Windows
    }

    fn step(&mut self, batches: &[Batch], _epoch: f64) -> Metrics {
        let (model, cfg) = (&self.model, &self.cfg);
        let mut list = Vec::with_capacity(batches.len());
        self.opt.minimize_mean(batches.len(), None, |i| {
            let (loss, m) = losses(model, cfg, &batches[i], true);
            list.push(m);
            loss
        });
        let mut m = mean_metrics(&list);
        m.insert("lr".into(), self.opt.lr);
        m
    }

    fn validate(&self, batch: &Batch) -> Metrics {
        tch::no_grad(|| losses(&self.model, &self.cfg, batch, false).1)
    }

    fn var_store(&self) -> &VarStore {
        &self.vs
    }

    fn var_store_mut(&mut self) -> &mut VarStore {
        &mut self.vs
    }

    fn optimizers(&mut self) -> Vec<&mut Adam> {
        vec![&mut self.opt]
    }
}
