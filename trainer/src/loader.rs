//! Batches from the cache: a [`BatchBuilder`] samples frame indices and gathers them (one
//! `index_select` per modality from the memory-mapped arrays, padding, normalised state,
//! augmentation drawn), and a [`Loader`] runs one on a background thread with a bounded queue
//! so the update rarely waits; the time it does wait is measured and reported. The image
//! arithmetic (conversion, shift, jitter) runs in [`RawBatch::finish`] on the training device,
//! so that the loader thread stays light and never competes with the update for the cores.

use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tch::{Device, Tensor};

use crate::augment;
use crate::cache::Cache;
use crate::config::{ModalityKind, TrainConfig};
use crate::models::Obs;
use crate::rng::Rng;
use crate::sampler::{Goal, GoalSampler, Spans, Window};

mod parts;

use parts::{RawPart, Source, finish_parts};

/// What a batch holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchKind {
    /// Windows for LMP.
    Windows,
    /// Windows with relabeled goals for TACO-RL.
    WindowsWithGoals,
    /// One-step transitions with goals for CQL+HER.
    Transitions,
}

/// One batch, on the CPU until [`Batch::to_device`].
#[derive(Debug)]
pub struct Batch {
    /// Windows: `[B, T, ..]`. Transitions: `[B, 2, ..]` (s, s').
    pub obs: Obs,
    /// Windows: `[B, T, 7]`, padded steps' continuous dims zero. Transitions: `[B, 7]`.
    pub actions: Tensor,
    pub goal: Option<Obs>,
    /// `[B]`, 1 where the goal was reached by the end of the segment.
    pub reward: Option<Tensor>,
    pub size: usize,
    /// The cache frames behind `obs`, flat (`[B·T]` or `[B·2]`), for inspection and tests.
    pub frames: Vec<i64>,
    /// Real (unpadded) length of each window; 2 for transitions.
    pub lens: Vec<usize>,
    /// The goal frame of each sample (empty without goals).
    pub goal_frames: Vec<i64>,
}

impl Batch {
    /// The same batch on `device`.
    pub fn to_device(self, device: Device) -> Self {
        let move_all = |obs: Obs| obs.into_iter().map(|t| t.to_device(device)).collect();
        Self {
            obs: move_all(self.obs),
            actions: self.actions.to_device(device),
            goal: self.goal.map(move_all),
            reward: self.reward.map(|r| r.to_device(device)),
            ..self
        }
    }

    /// `n` micro-batches of `size / n` samples each, in order (a trailing remainder is
    /// dropped): one batch spread over an accumulated update, for tests and benchmarks.
    pub fn chunks(&self, n: usize) -> Vec<Batch> {
        let n = n.max(1);
        let len = self.size / n;
        (0..n)
            .map(|i| {
                let start = i * len;
                let cut = |t: &Tensor| t.narrow(0, start as i64, len as i64);
                // `frames` holds T per sample, `goal_frames` one (or none).
                let slice = |v: &[i64]| {
                    let per = v.len() / self.size.max(1);
                    v[start * per..(start + len) * per].to_vec()
                };
                Batch {
                    obs: self.obs.iter().map(cut).collect(),
                    actions: cut(&self.actions),
                    goal: self.goal.as_ref().map(|g| g.iter().map(cut).collect()),
                    reward: self.reward.as_ref().map(cut),
                    size: len,
                    frames: slice(&self.frames),
                    lens: self.lens[start..start + len].to_vec(),
                    goal_frames: slice(&self.goal_frames),
                }
            })
            .collect()
    }

    /// The relabeled goal and reward of a batch with goals (TACO-RL, CQL+HER).
    ///
    /// # Panics
    /// On a `Windows` batch: learners get batches of their own kind, which always carry both.
    pub fn goal_and_reward(&self) -> (&Obs, &Tensor) {
        match (&self.goal, &self.reward) {
            (Some(g), Some(r)) => (g, r),
            _ => unreachable!("a batch without goals given to a goal-conditioned learner"),
        }
    }
}

/// A batch as the loader thread leaves it: frames gathered from the cache (uint8/int16),
/// augmentation drawn but not applied. [`RawBatch::finish`] turns it into a [`Batch`] on the
/// training device.
#[derive(Debug)]
pub struct RawBatch {
    parts: Vec<RawPart>,
    lead: Vec<i64>,
    goal: Option<Vec<RawPart>>,
    actions: Tensor,
    reward: Option<Tensor>,
    size: usize,
    frames: Vec<i64>,
    lens: Vec<usize>,
    goal_frames: Vec<i64>,
}

impl RawBatch {
    pub fn finish(self, device: Device) -> Batch {
        let goal_lead = [self.size as i64];
        Batch {
            obs: finish_parts(self.parts, device, &self.lead),
            actions: self.actions.to_device(device),
            goal: self.goal.map(|g| finish_parts(g, device, &goal_lead)),
            reward: self.reward.map(|r| r.to_device(device)),
            size: self.size,
            frames: self.frames,
            lens: self.lens,
            goal_frames: self.goal_frames,
        }
    }
}

/// Samples and assembles batches from one cache and a subset of its episodes.
#[derive(Debug)]
pub struct BatchBuilder {
    kind: BatchKind,
    sources: Vec<Source>,
    actions: Tensor,
    spans: Spans,
    starts: Vec<usize>,
    neighbours: Vec<i64>,
    knn_k: usize,
    /// Every frame of this builder's episodes: where a kNN goal comes from when its list is
    /// empty (the training split's builder never draws a validation frame).
    fallback: Vec<usize>,
    goals: GoalSampler,
    min_window: usize,
    max_window: usize,
    batch_size: usize,
    jitter: (f64, f64, f64),
    rng: Rng,
    pub augment: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum LoaderError {
    #[error("modality {0} is not in the cache")]
    Missing(String),
    #[error("no {what} to sample: every selected episode is shorter than {needed} steps")]
    NoSamples { what: &'static str, needed: usize },
}

impl BatchBuilder {
    /// `neighbours`: the `[N, k]` kNN table of the split `episodes` belong to when goals are
    /// relabeled (see [`crate::knn`]). Windows look up their last frame's neighbours (the
    /// reference's `seq_start + ws − 1`), transitions their first frame's (s, not s').
    pub fn new(
        cache: &Cache,
        cfg: &TrainConfig,
        kind: BatchKind,
        episodes: &[usize],
        neighbours: Option<&Tensor>,
        seed: u64,
    ) -> Result<Self, LoaderError> {
        let mut sources = Vec::new();
        for (name, k) in cfg.modality_kinds() {
            let array = cache
                .array(&name)
                .or_else(|| {
                    (name == "depth")
                        .then(|| cache.array("depth_static"))
                        .flatten()
                })
                .ok_or_else(|| LoaderError::Missing(name.clone()))?;
            let pad = cfg.image(&name).map_or(0, |i| i64::from(i.shift_pad));
            sources.push(match k {
                ModalityKind::Rgb(_) => Source::Rgb {
                    frames: array.shallow_clone(),
                    pad,
                },
                ModalityKind::Depth(_) => Source::Depth {
                    frames: array.shallow_clone(),
                    pad,
                    near_m: cfg.data.depth_near_m,
                    far_m: cfg.data.depth_far_m,
                },
                ModalityKind::RobotObs | ModalityKind::SceneObs => {
                    let norm = cache.meta.normalisation.get(&name);
                    let dim = array.size()[1] as usize;
                    let mean: Vec<f32> = norm.map_or(vec![0.0; dim], |n| {
                        n.mean.iter().map(|&v| v as f32).collect()
                    });
                    let std: Vec<f32> = norm.map_or(vec![1.0; dim], |n| {
                        n.std
                            .iter()
                            .map(|&v| if v > 1e-6 { v as f32 } else { 1.0 })
                            .collect()
                    });
                    Source::State {
                        values: array.shallow_clone(),
                        mean: Tensor::from_slice(&mean),
                        std: Tensor::from_slice(&std),
                    }
                }
            });
        }
        let actions = cache
            .array("actions")
            .ok_or_else(|| LoaderError::Missing("actions".into()))?;
        let (starts, what, needed) = match kind {
            BatchKind::Transitions => (cache.spans.transition_starts(episodes), "transitions", 2),
            _ => (
                cache.spans.window_starts(episodes, cfg.data.max_window),
                "windows",
                cfg.data.max_window,
            ),
        };
        if starts.is_empty() {
            return Err(LoaderError::NoSamples { what, needed });
        }
        let (neighbours, knn_k) = match neighbours {
            Some(t) => (
                Vec::<i64>::try_from(t.view([-1])).unwrap_or_default(),
                t.size()[1] as usize,
            ),
            None => (Vec::new(), 0),
        };
        Ok(Self {
            kind,
            sources,
            actions: actions.shallow_clone(),
            spans: cache.spans.clone(),
            starts,
            neighbours,
            knn_k,
            fallback: cache.spans.frames(episodes),
            goals: GoalSampler {
                geometric_p: cfg.rl.geometric_p,
                knn_prob: if knn_k > 0 { cfg.rl.knn_prob } else { 0.0 },
            },
            min_window: cfg.data.min_window,
            max_window: cfg.data.max_window,
            batch_size: if kind == BatchKind::Transitions {
                cfg.cql_her.batch_size
            } else {
                cfg.data.batch_size
            },
            jitter: (cfg.data.brightness, cfg.data.contrast, cfg.data.hue),
            rng: Rng::new(seed),
            augment: true,
        })
    }

    /// Restarts the sampling stream (validation draws the same batches every pass).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = Rng::new(seed);
    }

    /// Samples in one pass over the data (windows or transitions).
    pub fn samples(&self) -> usize {
        self.starts.len()
    }

    pub fn batch_size(&self) -> usize {
        self.batch_size
    }

    fn neighbours_of(&self, frame: usize) -> &[i64] {
        if self.knn_k == 0 {
            return &[];
        }
        &self.neighbours[frame * self.knn_k..(frame + 1) * self.knn_k]
    }

    /// Gathers `frames` of every modality from the cache and draws their augmentation.
    fn gather(&mut self, frames: &[i64]) -> Vec<RawPart> {
        let index = Tensor::from_slice(frames);
        let n = frames.len();
        let mut out = Vec::with_capacity(self.sources.len());
        for i in 0..self.sources.len() {
            let part = match &self.sources[i] {
                Source::Rgb { frames, pad } => {
                    let (pixels, pad) = (frames.index_select(0, &index), *pad);
                    let (shifts, jitter) = if self.augment {
                        let (b, c, h) = self.jitter;
                        (
                            Some(augment::draw_shifts(&mut self.rng, n, pad as u32)),
                            Some(augment::draw_jitter(&mut self.rng, n, b, c, h)),
                        )
                    } else {
                        (None, None)
                    };
                    RawPart::Rgb {
                        pixels,
                        pad,
                        shifts,
                        jitter,
                    }
                }
                Source::Depth {
                    frames,
                    pad,
                    near_m,
                    far_m,
                } => {
                    let (mm, pad, near_m, far_m) =
                        (frames.index_select(0, &index), *pad, *near_m, *far_m);
                    let shifts = self
                        .augment
                        .then(|| augment::draw_shifts(&mut self.rng, n, pad as u32));
                    RawPart::Depth {
                        mm,
                        pad,
                        shifts,
                        near_m,
                        far_m,
                    }
                }
                Source::State { values, mean, std } => {
                    RawPart::State((values.index_select(0, &index) - mean) / std)
                }
            };
            out.push(part);
        }
        out
    }

    /// The next batch, finished on the CPU.
    pub fn next_batch(&mut self) -> Batch {
        self.next_raw().finish(Device::Cpu)
    }

    /// The next batch as gathered (see [`RawBatch::finish`]).
    pub fn next_raw(&mut self) -> RawBatch {
        let b = self.batch_size;
        match self.kind {
            BatchKind::Windows | BatchKind::WindowsWithGoals => {
                let t = self.max_window;
                let mut frames = Vec::with_capacity(b * t);
                let mut mask = Vec::with_capacity(b * t * 7);
                let mut goals: Vec<Goal> = Vec::new();
                let mut lens = Vec::with_capacity(b);
                for _ in 0..b {
                    let start = self.starts[self.rng.below(self.starts.len())];
                    let len = self.rng.int_in(self.min_window, self.max_window);
                    let w = Window::new(start, len, t);
                    lens.push(len);
                    frames.extend(w.frames.iter().map(|&f| f as i64));
                    for j in 0..t {
                        let keep = if w.is_padding(j) { 0.0f32 } else { 1.0 };
                        mask.extend([keep, keep, keep, keep, keep, keep, 1.0]);
                    }
                    if self.kind == BatchKind::WindowsWithGoals {
                        let nb: Vec<i64> = self.neighbours_of(w.last()).to_vec();
                        goals.push(self.goals.sample(
                            &mut self.rng,
                            &self.spans,
                            start,
                            w.last(),
                            &nb,
                            &self.fallback,
                        ));
                    }
                }
                let parts = self.gather(&frames);
                let shape = [b as i64, t as i64, 7];
                let actions = self
                    .actions
                    .index_select(0, &Tensor::from_slice(&frames))
                    .view(shape)
                    * Tensor::from_slice(&mask).view(shape);
                let goal_frames: Vec<i64> = goals.iter().map(|g| g.frame as i64).collect();
                let (goal, reward) = if goals.is_empty() {
                    (None, None)
                } else {
                    let r: Vec<f32> = goals.iter().map(|g| g.reward).collect();
                    (
                        Some(self.gather(&goal_frames)),
                        Some(Tensor::from_slice(&r)),
                    )
                };
                RawBatch {
                    parts,
                    lead: vec![b as i64, t as i64],
                    goal,
                    actions,
                    reward,
                    size: b,
                    frames,
                    lens,
                    goal_frames,
                }
            }
            BatchKind::Transitions => {
                let mut frames = Vec::with_capacity(2 * b);
                let mut step = Vec::with_capacity(b);
                let mut gf = Vec::with_capacity(b);
                let mut r = Vec::with_capacity(b);
                for _ in 0..b {
                    let s = self.starts[self.rng.below(self.starts.len())];
                    frames.extend([s as i64, s as i64 + 1]);
                    step.push(s as i64);
                    // Keyed on s, the transition's first frame: a goal that looks like where
                    // the step starts.
                    let nb: Vec<i64> = self.neighbours_of(s).to_vec();
                    let g = self.goals.sample(
                        &mut self.rng,
                        &self.spans,
                        s,
                        s + 1,
                        &nb,
                        &self.fallback,
                    );
                    gf.push(g.frame as i64);
                    // The reference's rule: r = done = [goal == t + 1].
                    r.push(if g.offset.is_some() && g.frame == s + 1 {
                        1.0f32
                    } else {
                        0.0
                    });
                }
                RawBatch {
                    parts: self.gather(&frames),
                    lead: vec![b as i64, 2],
                    goal: Some(self.gather(&gf)),
                    actions: self.actions.index_select(0, &Tensor::from_slice(&step)),
                    reward: Some(Tensor::from_slice(&r)),
                    size: b,
                    frames,
                    lens: vec![2; b],
                    goal_frames: gf,
                }
            }
        }
    }
}

/// What the loader thread hands over: a batch gathered (converted and augmented by the
/// trainer on its device), or finished on the loader thread (see [`FinishOn`]).
#[derive(Debug)]
pub enum Loaded {
    Gathered(RawBatch),
    Finished(Batch),
}

impl Loaded {
    /// The batch on `device`: finished now if it was only gathered.
    pub fn finish(self, device: Device) -> Batch {
        match self {
            Self::Gathered(raw) => raw.finish(device),
            Self::Finished(batch) if device == Device::Cpu => batch,
            Self::Finished(batch) => batch.to_device(device),
        }
    }
}

/// A [`BatchBuilder`] on a background thread, `prefetch` batches ahead.
#[derive(Debug)]
pub struct Loader {
    rx: Option<Receiver<Loaded>>,
    handle: Option<JoinHandle<()>>,
    /// Total time [`Loader::recv`] spent waiting for a batch.
    pub waited: Duration,
}

/// Where a batch's conversion and augmentation (the random shift and colour jitter, ≈ 25 ms
/// for the cpu preset's batch on two cores) run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FinishOn {
    /// On the loader thread, overlapping the update: for CPU training with a core the
    /// update's threads leave free.
    LoaderThread,
    /// In the trainer, on its device: on a GPU it is a few ms, and on a CPU whose cores the
    /// update already fills, a second busy thread only slows the update down (measured on 2
    /// cores: 129 ms per LMP update against 101 ms, see docs/benchmarks.md's `train` notes).
    Trainer,
}

impl FinishOn {
    /// The choice for training on `device` with the update's `threads` intra-op threads.
    pub fn for_training(device: Device, threads: i32) -> Self {
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
        if device == Device::Cpu && cores > usize::try_from(threads).unwrap_or(usize::MAX) {
            Self::LoaderThread
        } else {
            Self::Trainer
        }
    }
}

impl Loader {
    /// Starts the thread; `finish` says whether it also converts and augments.
    pub fn spawn(mut builder: BatchBuilder, prefetch: usize, finish: FinishOn) -> Self {
        let (tx, rx): (SyncSender<Loaded>, _) = sync_channel(prefetch.max(1));
        let (ready_tx, ready_rx) = sync_channel::<()>(1);
        let threads = tch::get_num_threads();
        let finish_here = finish == FinishOn::LoaderThread;
        let handle = std::thread::Builder::new()
            .name("taco-loader".into())
            .spawn(move || {
                // One intra-op thread for the gathers here, so that they never start an OpenMP
                // team competing with the update's. (OpenMP's count is per thread; libtorch also
                // sets MKL's, which is process-wide: the spawner restores it below.)
                // libtorch initialises a thread's count lazily, at its first parallel op, from
                // the process-wide value: initialise first, then set, so that it sticks.
                let _ = tch::get_num_threads();
                tch::set_num_threads(1);
                let _ = ready_tx.send(());
                // Stops when the trainer drops the receiver.
                loop {
                    let raw = builder.next_raw();
                    let item = if finish_here {
                        Loaded::Finished(raw.finish(Device::Cpu))
                    } else {
                        Loaded::Gathered(raw)
                    };
                    if tx.send(item).is_err() {
                        break;
                    }
                }
            })
            .ok();
        if handle.is_some() {
            let _ = ready_rx.recv();
        }
        tch::set_num_threads(threads);
        Self {
            rx: Some(rx),
            handle,
            waited: Duration::ZERO,
        }
    }

    /// The next batch; `None` only if the loader thread died.
    pub fn recv(&mut self) -> Option<Loaded> {
        let t0 = Instant::now();
        let b = self.rx.as_ref()?.recv().ok();
        self.waited += t0.elapsed();
        b
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        drop(self.rx.take());
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Splits episodes into (train, validation): the last `fraction` of them in id order (ids
/// are time-sortable, so validation is the latest play), at least one when there are two.
pub fn split_episodes(count: usize, fraction: f64) -> (Vec<usize>, Vec<usize>) {
    if count < 2 || fraction <= 0.0 {
        return ((0..count).collect(), Vec::new());
    }
    let val = ((count as f64 * fraction).ceil() as usize).clamp(1, count - 1);
    ((0..count - val).collect(), (count - val..count).collect())
}
