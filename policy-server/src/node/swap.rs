//! Checkpoint following: an announced checkpoint is fetched and verified, loaded off the
//! runtime, and swapped in behind the requests already queued.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use taco_bus::Bus;
use taco_proto::{CheckpointAnnouncement, PolicyInfo};

use crate::handle::EngineHandle;
use crate::model::LoadedPolicy;

use super::ServeError;

pub(super) struct SwapWorker {
    pub(super) bus: Bus,
    pub(super) handle: EngineHandle,
    pub(super) info: Arc<Mutex<PolicyInfo>>,
    pub(super) swapping: Arc<std::sync::atomic::AtomicBool>,
    pub(super) pending: Arc<Mutex<Option<CheckpointAnnouncement>>>,
    pub(super) cache: PathBuf,
    pub(super) timeout: Duration,
}

/// Swaps in the newest pending announcement until none is left; one worker at a time (the
/// `swapping` flag), so announcements that arrive during a fetch are not lost, only
/// superseded by newer ones.
pub(super) async fn swap_worker(w: SwapWorker) {
    use std::sync::atomic::Ordering;
    loop {
        loop {
            let next = w.pending.lock().ok().and_then(|mut p| p.take());
            let Some(ann) = next else { break };
            let current = w
                .info
                .lock()
                .map(|i| i.checkpoint_id.clone())
                .unwrap_or_default();
            if ann.checkpoint_id == current {
                continue;
            }
            let dest = w.cache.join(&ann.name);
            match swap_in(&w.bus, &w.handle, &ann, &dest, w.timeout, w.handle.device()).await {
                Ok(new_info) => {
                    if let Ok(mut i) = w.info.lock() {
                        *i = new_info;
                    }
                }
                Err(e) => {
                    tracing::warn!(checkpoint = %ann.checkpoint_id, error = %e, "checkpoint not swapped in");
                }
            }
        }
        w.swapping.store(false, Ordering::SeqCst);
        // One may have come in after the last take and before the store.
        let more = w.pending.lock().map(|p| p.is_some()).unwrap_or(false);
        if !more || w.swapping.swap(true, Ordering::SeqCst) {
            return;
        }
    }
}

pub(super) async fn swap_in(
    bus: &Bus,
    handle: &EngineHandle,
    ann: &CheckpointAnnouncement,
    dest: &std::path::Path,
    timeout: Duration,
    device: tch::Device,
) -> Result<PolicyInfo, ServeError> {
    tracing::info!(checkpoint = %ann.checkpoint_id, "new checkpoint announced; fetching");
    let ckpt =
        taco_trainer::node::fetch(bus, &ann.name, Some(&ann.checkpoint_id), dest, timeout).await?;
    let policy = tokio::task::spawn_blocking(move || LoadedPolicy::load(&ckpt, device))
        .await
        .map_err(ServeError::Join)??;
    handle
        .swap(policy)
        .await
        .ok_or_else(|| ServeError::Thread("the inference thread has stopped".into()))
}
