//! The demo's and the experiment's learning stages run the libraries behind `taco train`,
//! `taco serve` and `taco eval` inside one process: checkpoints served over a loopback pair of
//! Zenoh sessions, an evaluation against them, and progress bars for both. One copy here, so
//! that the demo stays what the experiment does at a smaller size.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use taco_bus::Bus;
use taco_policy_server::{LoadedPolicy, ServeArgs, ServeError, ServeReport};
use taco_trainer::learner::Metrics;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// Training steps as a progress bar, with the loss (or, for a critic, its Bellman error).
pub(crate) struct StepsBar(pub(crate) indicatif::ProgressBar);

impl taco_trainer::train::Observer for StepsBar {
    fn step(&mut self, step: u64, total: u64, m: &Metrics) {
        self.0.set_length(total);
        self.0.set_position(step);
        if let Some((k, v)) = m
            .get_key_value("loss")
            .or_else(|| m.get_key_value("q1_bellman"))
        {
            self.0.set_message(format!("{k} {v:.3}"));
        }
    }
}

/// A server's stop signal and its task.
type Running = (
    oneshot::Sender<()>,
    JoinHandle<Result<ServeReport, ServeError>>,
);

/// Checkpoints served on one bus, each as `taco/policies/<name>`, until [`Servers::stop`].
pub(crate) struct Servers {
    bus: Bus,
    cache: PathBuf,
    running: Vec<Running>,
}

impl Servers {
    /// Servers on `bus`; pulled checkpoints are kept under `cache`.
    pub(crate) fn new(bus: Bus, cache: PathBuf) -> Self {
        Self {
            bus,
            cache,
            running: Vec::new(),
        }
    }

    /// Serves the checkpoint the run in `run_dir` chose (selected, else latest) as `name`;
    /// the served checkpoint's id and algorithm.
    pub(crate) fn serve(
        &mut self,
        run_dir: &Path,
        name: &'static str,
        device: taco_trainer::Device,
    ) -> anyhow::Result<(String, taco_trainer::Algorithm)> {
        let ck = taco_trainer::train::resolve_checkpoint(run_dir)?;
        let policy = LoadedPolicy::load(&ck, device)
            .with_context(|| format!("loading {}", ck.meta_path.display()))?;
        let served = (policy.id.clone(), policy.algorithm);
        let args = ServeArgs::in_process(self.cache.clone());
        let (stop, stopped) = oneshot::channel::<()>();
        let bus = self.bus.clone();
        let task = tokio::spawn(async move {
            taco_policy_server::node::serve_policy(&bus, policy, name, &args, async {
                let _ = stopped.await;
            })
            .await
        });
        self.running.push((stop, task));
        Ok(served)
    }

    /// Stops every server; the act requests they answered in all.
    pub(crate) async fn stop(self) -> anyhow::Result<u64> {
        let mut requests = 0;
        for (stop, task) in self.running {
            let _ = stop.send(());
            requests += task.await.context("a policy server panicked")??.requests;
        }
        Ok(requests)
    }
}

/// `taco eval` with `args` on `client`, the cases done as a progress bar.
pub(crate) async fn evaluate(
    client: &Bus,
    args: &taco_eval::node::EvalArgs,
) -> Result<taco_eval::node::EvalReport, taco_eval::node::EvalError> {
    let pb = crate::progress_bar("eval", "{pos}/{len} {msg}");
    let report = taco_eval::node::run_on(Some(client), args, |what, done, total| {
        pb.set_length(total);
        pb.set_position(done);
        pb.set_message(what.to_owned());
    })
    .await;
    pb.finish_and_clear();
    report
}
