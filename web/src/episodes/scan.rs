//! The background scan: a view's whole series (and, raw, every teleop event) read once on a
//! thread of its own when a request's window is too big to read at once, at most
//! [`MAX_SCANS`] at a time, kept per file version and view. Requests answer from it once done.
//! Chunks are read straight from the file, so a scan does not evict playback's chunk cache.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::events::teleop_events;
use super::{Episodes, File, SeriesGroup, TimelineEvent, View};

/// Most whole-file scans running at once.
const MAX_SCANS: usize = 2;

/// A running scan's place among [`MAX_SCANS`], given back when the scan thread ends (also when it
/// could not start).
#[derive(Debug)]
struct ScanSlot(Arc<AtomicUsize>);

impl Drop for ScanSlot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// A whole-file series scan.
#[derive(Debug, Clone)]
pub(super) enum Scan {
    Running,
    Failed,
    Done(Arc<ScanResult>),
}

/// What a whole-file scan read: the view's plot groups and (raw view) every teleop event.
#[derive(Debug)]
pub(super) struct ScanResult {
    pub(super) groups: Vec<SeriesGroup>,
    pub(super) teleop_events: Vec<TimelineEvent>,
}

/// Sorts a group's samples by time (chunks may overlap in time).
fn sort_group(g: &mut SeriesGroup) {
    let mut order: Vec<usize> = (0..g.t_s.len()).collect();
    order.sort_by(|&a, &b| g.t_s[a].total_cmp(&g.t_s[b]));
    g.t_s = order.iter().map(|&i| g.t_s[i]).collect();
    for col in &mut g.values {
        *col = order.iter().map(|&i| col[i]).collect();
    }
}

impl Episodes {
    /// Reads a view's whole series once in the background (one scan per file at a time).
    pub(super) fn start_scan(
        self: &Arc<Self>,
        key: String,
        file: File,
        channels: Vec<u16>,
        view: View,
        origin: u64,
        offset: i64,
    ) {
        if self.scans.get(&key).is_some() {
            return;
        }
        // At most two scans at once (each keeps a core busy); a later request starts this one.
        if self
            .scanning
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < MAX_SCANS).then_some(n + 1)
            })
            .is_err()
        {
            return;
        }
        self.scans.put(key.clone(), Scan::Running);
        let slot = ScanSlot(Arc::clone(&self.scanning));
        // A weak handle: a dashboard that stops ends its scans.
        let me = Arc::downgrade(self);
        let failed_key = key.clone();
        let spawned = std::thread::Builder::new()
            .name("web-series-scan".into())
            .spawn(move || {
                let _slot = slot;
                let started = std::time::Instant::now();
                let all: Vec<usize> = file.index.chunks_with(&channels, 0, u64::MAX);
                let mut runs = Vec::with_capacity(all.len());
                for i in all {
                    if me.strong_count() == 0 {
                        return;
                    }
                    // Straight from the file: a whole-file scan must not evict playback's chunks.
                    match file.index.decode_chunk(file.read(), i) {
                        Ok(msgs) => runs.push(
                            msgs.into_iter()
                                .filter(|m| channels.contains(&m.channel_id))
                                .collect::<Vec<_>>(),
                        ),
                        Err(e) => {
                            tracing::warn!(file = %key, error = %e, "series scan failed");
                            if let Some(me) = me.upgrade() {
                                me.scans.put(key, Scan::Failed);
                            }
                            return;
                        }
                    }
                }
                let event_ch = Self::channel_ending(&file.index, "/teleop/event")
                    .filter(|_| view == View::Raw);
                let mut teleop = teleop_events(
                    runs.iter()
                        .flatten()
                        .filter(|m| Some(m.channel_id) == event_ch),
                    origin,
                );
                teleop.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
                for run in &mut runs {
                    run.retain(|m| Some(m.channel_id) != event_ch);
                }
                let mut groups = Self::decode_groups(view, &file.index, &runs, origin, offset);
                for g in &mut groups {
                    sort_group(g);
                }
                tracing::info!(
                    file = %key,
                    chunks = runs.len(),
                    seconds = started.elapsed().as_secs_f64(),
                    "series scan done"
                );
                if let Some(me) = me.upgrade() {
                    let result = ScanResult {
                        groups,
                        teleop_events: teleop,
                    };
                    me.scans.put(key, Scan::Done(Arc::new(result)));
                }
            });
        if spawned.is_err() {
            self.scans.put(failed_key, Scan::Failed);
        }
    }
}
