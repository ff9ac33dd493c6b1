//! Sessions and batched inference: the state a served policy keeps per client (goal, latent
//! plan, RNN hidden state, step count, random generator) and one forward pass for every
//! request that is waiting.
//!
//! A session re-plans every `plan_duration_steps` steps with the high-level policy and steps
//! the RNN decoder once per request in between, carrying its hidden state (the hidden state is
//! reset at each re-plan, as the reference's `clear_hidden_state`). A request whose goal
//! differs from the session's resets it; a checkpoint swap resets every session at its next
//! request (plans and hidden states of one network mean nothing to another). Each session
//! draws its sampling noise from its own generator seeded by its id and by how many goals it
//! has had, so the actions of a session are the same whether it shares a forward pass or not,
//! and each subgoal of a chain gets a stream of its own (a goal that comes back does not
//! replay the noise of its first visit).
//!
//! Nothing here knows the bus: [`Engine::act`] takes decoded requests and returns replies.

use std::collections::{HashMap, VecDeque};
use std::time::Instant;

use taco_proto::{ActReply, ActRequest, ErrorCode, Observation, ServerTiming};
use taco_trainer::models::{CONTINUOUS_DIMS, Obs};
use taco_trainer::rng::Rng;
use tch::Tensor;

use crate::model::{LoadedPolicy, draw_noise, draw_normal};

/// A request and when it reached the server (process clock, ns).
#[derive(Debug)]
pub struct Pending {
    pub request: ActRequest,
    pub received_ns: u64,
}

/// A refused request: the code and message of the error reply. It shows as its message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct ActError {
    pub code: ErrorCode,
    pub message: String,
}

impl ActError {
    fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }
}

struct Session {
    checkpoint_id: String,
    goal_raw: Observation,
    goal: Obs,
    plan: Option<Tensor>,
    hidden: Option<Tensor>,
    steps_since_plan: u32,
    plan_id: u64,
    /// Goals this session had before its current one.
    goal_serial: u64,
    rng: Rng,
    last_used: Instant,
}

/// Sessions are dropped after this long without a request.
const SESSION_IDLE_S: u64 = 600;
/// At most this many sessions are kept; the least recently used goes first (a session holds
/// its goal as tensors, up to a megabyte for the paper's image sizes).
pub const MAX_SESSIONS: usize = 512;
/// Requests per forward pass at most.
pub const MAX_BATCH: usize = 64;
/// Latency samples kept for the status percentiles.
const LATENCY_WINDOW: usize = 1024;

/// Counters and the latency window behind the status message.
#[derive(Debug, Default, Clone)]
pub struct EngineStats {
    pub requests: u64,
    pub errors: u64,
    pub swaps: u64,
    pub passes: u64,
    latencies_ms: VecDeque<f64>,
    batches: VecDeque<f64>,
}

impl EngineStats {
    fn record(&mut self, latency_ms: f64) {
        if self.latencies_ms.len() == LATENCY_WINDOW {
            self.latencies_ms.pop_front();
        }
        self.latencies_ms.push_back(latency_ms);
    }

    fn record_batch(&mut self, rows: usize) {
        if self.batches.len() == LATENCY_WINDOW {
            self.batches.pop_front();
        }
        self.batches.push_back(rows as f64);
        self.passes += 1;
    }

    /// The `q` quantile (0..1) of the recent server-side latencies, ms (0 when none).
    pub fn latency_quantile_ms(&self, q: f64) -> f64 {
        let mut v: Vec<f64> = self.latencies_ms.iter().copied().collect();
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(f64::total_cmp);
        let i = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
        v[i]
    }

    pub fn mean_batch(&self) -> f64 {
        if self.batches.is_empty() {
            0.0
        } else {
            self.batches.iter().sum::<f64>() / self.batches.len() as f64
        }
    }
}

/// The served policy and its sessions.
pub struct Engine {
    policy: LoadedPolicy,
    sessions: HashMap<String, Session>,
    seed: u64,
    pub stats: EngineStats,
}

/// The noise seed of a session's `goal_serial`-th goal (0 for its first).
fn seed_of(seed: u64, session_id: &str, goal_serial: u64) -> u64 {
    // FNV-1a: stable across runs and platforms, unlike the std hasher.
    let h = session_id
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325 ^ seed, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
    // The first goal keeps the stream it always had; later ones are spread by the golden
    // ratio (the generator mixes its seed further).
    h ^ goal_serial.wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

struct Row {
    index: usize,
    session_id: String,
    stamp_ns: u64,
    seq: u64,
    queue_ns: u64,
    obs: Obs,
    preprocess_ns: u64,
    replan: bool,
}

impl std::fmt::Debug for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("policy", &self.policy.id)
            .field("sessions", &self.sessions.len())
            .finish_non_exhaustive()
    }
}

impl Engine {
    pub fn new(policy: LoadedPolicy, seed: u64) -> Self {
        Self {
            policy,
            sessions: HashMap::new(),
            seed,
            stats: EngineStats::default(),
        }
    }

    pub fn policy(&self) -> &LoadedPolicy {
        &self.policy
    }

    /// Serves `policy` from the next request on; sessions re-plan on it.
    pub fn swap(&mut self, policy: LoadedPolicy) {
        tracing::info!(from = %self.policy.id, to = %policy.id, "checkpoint swapped in");
        self.policy = policy;
        self.stats.swaps += 1;
    }

    /// Sessions used within `window`.
    pub fn active_sessions(&self, window: std::time::Duration) -> usize {
        self.sessions
            .values()
            .filter(|s| s.last_used.elapsed() < window)
            .count()
    }

    /// Answers `batch` in order. Rows of distinct sessions share one forward pass; a session
    /// that appears twice is served in a second pass, after its first request.
    pub fn act(
        &mut self,
        batch: Vec<Pending>,
        now_ns: impl Fn() -> u64,
    ) -> Vec<Result<ActReply, ActError>> {
        self.sessions
            .retain(|_, s| s.last_used.elapsed().as_secs() < SESSION_IDLE_S);
        let mut out: Vec<Option<Result<ActReply, ActError>>> =
            (0..batch.len()).map(|_| None).collect();
        let mut remaining: Vec<(usize, Pending)> = batch.into_iter().enumerate().collect();
        while !remaining.is_empty() {
            let mut seen = std::collections::HashSet::new();
            let (now, later): (Vec<_>, Vec<_>) = remaining
                .into_iter()
                .partition(|(_, p)| seen.insert(p.request.session_id.clone()));
            let start_ns = now_ns();
            for (i, result) in self.pass(now, start_ns) {
                out[i] = Some(result);
            }
            remaining = later;
        }
        out.into_iter()
            .map(|r| {
                let r = r.unwrap_or_else(|| Err(ActError::new(ErrorCode::Internal, "unanswered")));
                self.stats.requests += 1;
                match &r {
                    Ok(reply) => {
                        let t = reply.timing;
                        self.stats
                            .record((t.queue_ns + t.preprocess_ns + t.inference_ns) as f64 / 1e6);
                    }
                    Err(_) => self.stats.errors += 1,
                }
                r
            })
            .collect()
    }

    /// Prepares a session for `req`: creates or resets it on a new goal or checkpoint.
    fn prepare(&mut self, req: &ActRequest) -> Result<(), ActError> {
        let policy = &self.policy;
        let existing = self.sessions.get(&req.session_id);
        let reset = match (existing, &req.goal) {
            (None, None) => {
                return Err(ActError::new(
                    ErrorCode::BadRequest,
                    format!(
                        "session {:?} is new: its first request must carry a goal",
                        req.session_id
                    ),
                ));
            }
            (None, Some(_)) => true,
            (Some(s), Some(g)) => s.checkpoint_id != policy.id || &s.goal_raw != g,
            (Some(s), None) => s.checkpoint_id != policy.id,
        };
        if !reset {
            return Ok(());
        }
        let goal_raw = match (&req.goal, existing) {
            (Some(g), _) => g.clone(),
            (None, Some(s)) => s.goal_raw.clone(),
            (None, None) => unreachable!("refused above"),
        };
        let goal = policy
            .preprocess(&goal_raw)
            .map_err(|e| ActError::new(ErrorCode::WrongShape, format!("goal: {e}")))?;
        let plan_id = existing.map_or(0, |s| s.plan_id);
        let goal_serial = existing.map_or(0, |s| s.goal_serial + 1);
        let rng = Rng::new(seed_of(self.seed, &req.session_id, goal_serial));
        if existing.is_none() && self.sessions.len() >= MAX_SESSIONS {
            let oldest = self
                .sessions
                .iter()
                .min_by_key(|(_, s)| s.last_used)
                .map(|(id, _)| id.clone());
            if let Some(id) = oldest {
                self.sessions.remove(&id);
            }
        }
        self.sessions.insert(
            req.session_id.clone(),
            Session {
                checkpoint_id: policy.id.clone(),
                goal_raw,
                goal,
                plan: None,
                hidden: None,
                steps_since_plan: 0,
                plan_id,
                goal_serial,
                rng,
                last_used: Instant::now(),
            },
        );
        Ok(())
    }

    fn pass(
        &mut self,
        batch: Vec<(usize, Pending)>,
        start_ns: u64,
    ) -> Vec<(usize, Result<ActReply, ActError>)> {
        let mut results = Vec::new();
        let mut rows = Vec::new();
        for (index, p) in batch {
            let t0 = Instant::now();
            let req = &p.request;
            let queue_ns = start_ns.saturating_sub(p.received_ns);
            let prepared = self.prepare(req).and_then(|()| {
                self.policy
                    .preprocess(&req.observation)
                    .map_err(|e| ActError::new(ErrorCode::WrongShape, format!("observation: {e}")))
            });
            match prepared {
                Ok(obs) => {
                    let s = self.sessions.get(&req.session_id).expect("prepared above");
                    let replan =
                        s.plan.is_none() || s.steps_since_plan >= self.policy.plan_duration_steps();
                    rows.push(Row {
                        index,
                        session_id: req.session_id.clone(),
                        stamp_ns: req.stamp_ns,
                        seq: req.seq,
                        queue_ns,
                        obs,
                        preprocess_ns: t0.elapsed().as_nanos() as u64,
                        replan,
                    });
                }
                Err(e) => results.push((index, Err(e))),
            }
        }
        if rows.is_empty() {
            return results;
        }
        let t_inf = Instant::now();
        let actions = self.forward(&rows);
        let inference_ns = t_inf.elapsed().as_nanos() as u64;
        self.stats.record_batch(rows.len());
        for (row, action) in rows.iter().zip(actions) {
            let plan_id = self.sessions.get(&row.session_id).map_or(0, |s| s.plan_id);
            results.push((
                row.index,
                Ok(ActReply {
                    session_id: row.session_id.clone(),
                    request_stamp_ns: row.stamp_ns,
                    request_seq: row.seq,
                    action,
                    plan_id,
                    checkpoint_id: self.policy.id.clone(),
                    timing: ServerTiming {
                        queue_ns: row.queue_ns,
                        preprocess_ns: row.preprocess_ns,
                        inference_ns,
                    },
                }),
            ));
        }
        results
    }

    /// One forward pass over `rows` (distinct sessions): re-plans where due, one decoder
    /// step for all; updates the sessions.
    fn forward(&mut self, rows: &[Row]) -> Vec<[f32; 7]> {
        let policy = &self.policy;
        let obs_refs: Vec<&Obs> = rows.iter().map(|r| &r.obs).collect();
        let s = policy.stack(&obs_refs);
        let p = policy.plan_dim();
        if !policy.has_decoder() {
            let goals: Vec<&Obs> = rows
                .iter()
                .map(|r| &self.sessions[&r.session_id].goal)
                .collect();
            let g = policy.stack(&goals);
            let none = Tensor::zeros([0], tch::kind::FLOAT_CPU);
            let (a, _) = policy.act(&s, Some(&g), &none, None, (&none, &none));
            for r in rows {
                if let Some(sess) = self.sessions.get_mut(&r.session_id) {
                    sess.plan_id += 1;
                    sess.last_used = Instant::now();
                }
            }
            return to_actions(&a);
        }
        // Re-plan the rows that are due, in one call.
        let due: Vec<usize> = (0..rows.len()).filter(|&i| rows[i].replan).collect();
        if !due.is_empty() {
            let idx = Tensor::from_slice(&due.iter().map(|&i| i as i64).collect::<Vec<_>>())
                .to_device(policy.device);
            let s_due: Obs = s.iter().map(|t| t.index_select(0, &idx)).collect();
            let goals: Vec<&Obs> = due
                .iter()
                .map(|&i| &self.sessions[&rows[i].session_id].goal)
                .collect();
            let g = policy.stack(&goals);
            let mut eps = Vec::with_capacity(due.len() * p as usize);
            for &i in &due {
                let sess = self
                    .sessions
                    .get_mut(&rows[i].session_id)
                    .expect("row session");
                eps.extend(draw_normal(&mut sess.rng, p as usize));
            }
            let eps = Tensor::from_slice(&eps).view([due.len() as i64, p]);
            let plans = policy.plan(&s_due, &g, &eps);
            for (k, &i) in due.iter().enumerate() {
                let sess = self
                    .sessions
                    .get_mut(&rows[i].session_id)
                    .expect("row session");
                sess.plan = Some(plans.get(k as i64).to_device(tch::Device::Cpu));
                sess.hidden = policy.initial_hidden();
                sess.steps_since_plan = 0;
                sess.plan_id += 1;
            }
        }
        let k = policy.mixtures();
        let mut plans = Vec::with_capacity(rows.len());
        let mut hiddens = Vec::with_capacity(rows.len());
        let mut u_comp = Vec::new();
        let mut u_val = Vec::new();
        for r in rows {
            let sess = self.sessions.get_mut(&r.session_id).expect("row session");
            plans.push(sess.plan.as_ref().expect("planned above").shallow_clone());
            hiddens.push(sess.hidden.as_ref().map_or_else(
                || policy.initial_hidden().expect("decoder"),
                Tensor::shallow_clone,
            ));
            let (c, v) = draw_noise(&mut sess.rng, k);
            u_comp.extend(c);
            u_val.extend(v);
        }
        let b = rows.len() as i64;
        let plan = Tensor::stack(&plans, 0);
        let hidden = Tensor::cat(&hiddens, 1);
        let u_comp = Tensor::from_slice(&u_comp).view([b, 1, CONTINUOUS_DIMS, k]);
        let u_val = Tensor::from_slice(&u_val).view([b, 1, CONTINUOUS_DIMS]);
        let (a, h) = policy.act(&s, None, &plan, Some(&hidden), (&u_comp, &u_val));
        for (i, r) in rows.iter().enumerate() {
            let sess = self.sessions.get_mut(&r.session_id).expect("row session");
            if let Some(h) = &h {
                sess.hidden = Some(h.narrow(1, i as i64, 1).copy());
            }
            sess.steps_since_plan += 1;
            sess.last_used = Instant::now();
        }
        to_actions(&a)
    }
}

fn to_actions(a: &Tensor) -> Vec<[f32; 7]> {
    let a = a
        .to_device(tch::Device::Cpu)
        .to_kind(tch::Kind::Float)
        .contiguous();
    let flat: Vec<f32> = Vec::try_from(a.view([-1])).unwrap_or_default();
    flat.chunks_exact(7)
        .map(|c| {
            let mut out = [0.0f32; 7];
            for (o, v) in out.iter_mut().zip(c) {
                // The robot side clips as well; a non-finite value would be refused on the
                // wire, so it becomes "no motion".
                *o = if v.is_finite() {
                    v.clamp(-1.0, 1.0)
                } else {
                    0.0
                };
            }
            out[6] = if c[6] >= 0.0 { 1.0 } else { -1.0 };
            out
        })
        .collect()
}
