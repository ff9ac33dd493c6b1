//! Closed loops started by `policy/control`: the robot's state, cameras and scene followed,
//! the model acting at its rate, absolute targets through the safety filter, and every way a
//! loop stops (stop, stale inputs, timeout).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use taco_bus::{Bus, BusError, Delivery, RawSample};
use taco_proto::na::ActionFrame;
use taco_proto::{
    ActRequest, EeCommand, Goal, Observation, PolicyInfo, RobotState, SceneState, WireMessage,
    now_ns,
};
use tokio::sync::watch;

use crate::control::{RelativeController, policy_safety};
use crate::engine::Pending;
use crate::goals;
use crate::handle::EngineHandle;

use super::ServeError;

pub(super) struct LoopContext {
    pub(super) bus: Bus,
    pub(super) handle: EngineHandle,
    pub(super) info: Arc<Mutex<PolicyInfo>>,
    pub(super) robots: Arc<Mutex<Vec<String>>>,
    pub(super) datasets: Option<PathBuf>,
}

/// The latest sample of one input and when it arrived.
pub(super) struct Latest {
    pub(super) sub: taco_bus::RawSubscriber,
    pub(super) last: Option<RawSample>,
    pub(super) what: String,
}

impl Latest {
    async fn new(bus: &Bus, key: &str, what: String) -> Result<Self, BusError> {
        Ok(Self {
            sub: bus.raw_subscriber(key, Delivery::Latest).await?,
            last: None,
            what,
        })
    }

    fn poll(&mut self) -> Option<&RawSample> {
        if let Some(s) = self.sub.try_recv() {
            self.last = Some(s);
        }
        self.last.as_ref()
    }
}

/// One robot driven by the policy until stopped; returns why it stopped.
pub(super) async fn closed_loop(
    ctx: &LoopContext,
    robot: &str,
    goal: &Goal,
    timeout_s: Option<f64>,
    mut stop: watch::Receiver<bool>,
) -> String {
    if let Ok(mut r) = ctx.robots.lock() {
        r.push(robot.to_owned());
    }
    let reason = match drive(ctx, robot, goal, timeout_s, &mut stop).await {
        Ok(reason) => reason,
        Err(e) => format!("error: {e}"),
    };
    if let Ok(mut r) = ctx.robots.lock()
        && let Some(i) = r.iter().position(|x| x == robot)
    {
        r.remove(i);
    }
    reason
}

pub(super) async fn drive(
    ctx: &LoopContext,
    robot: &str,
    goal: &Goal,
    timeout_s: Option<f64>,
    stop: &mut watch::Receiver<bool>,
) -> Result<String, ServeError> {
    let mut info = ctx
        .info
        .lock()
        .map(|i| i.clone())
        .map_err(|_| ServeError::Thread("info lock poisoned".into()))?;
    let keys = ctx.bus.keys().clone();
    let goal_obs = goals::resolve(
        goal,
        &info.cameras,
        ctx.datasets.as_deref(),
        info.rate_hz as u32,
    )?;
    let mut state = Latest::new(&ctx.bus, &keys.robot_state(), "robot/state".into()).await?;
    let mut scene = match info.scene_obs_dim {
        0 => None,
        _ => Some(Latest::new(&ctx.bus, &keys.sim_scene(), "sim/scene".into()).await?),
    };
    let mut cams = Vec::new();
    for c in &info.cameras {
        let key = if c.encoding == "16UC1" {
            keys.camera_depth(&c.camera)?
        } else {
            keys.camera_rgb(&c.camera)?
        };
        cams.push((c.clone(), Latest::new(&ctx.bus, &key, key.clone()).await?));
    }
    let cmd_pub = ctx.bus.publisher::<EeCommand>(&keys.robot_cmd()).await?;
    let frame = ActionFrame::parse(&info.action.frame).unwrap_or(ActionFrame::World);
    let mut controller = RelativeController::new(
        frame,
        info.action.pos_scale_m,
        info.action.rot_scale_rad,
        policy_safety(info.rate_hz),
    )?;
    let period = Duration::from_secs_f64(1.0 / info.rate_hz.max(0.1));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let started = tokio::time::Instant::now();
    // Inputs get a grace period to arrive after subscribing.
    let grace = Duration::from_millis(1000);
    // A fresh session per loop: a restarted loop must not inherit the last one's plan.
    let session = format!("closed-loop/{robot}/{}", now_ns());
    let mut first = true;
    let mut steps = 0u64;
    tracing::info!(robot, policy = %info.name, checkpoint = %info.checkpoint_id, "closed loop started");
    loop {
        tokio::select! {
            _ = stop.changed() => return Ok(format!("stopped after {steps} steps")),
            _ = tick.tick() => {}
        }
        if *stop.borrow() {
            return Ok(format!("stopped after {steps} steps"));
        }
        if let Some(t) = timeout_s
            && started.elapsed().as_secs_f64() > t
        {
            return Ok(format!("timeout after {t} s ({steps} steps)"));
        }
        let now = now_ns();
        let in_grace = started.elapsed() < grace && steps == 0;
        // Every input must be fresh; a stale or missing one stops the robot.
        let mut inputs: Vec<&mut Latest> = vec![&mut state];
        if let Some(s) = scene.as_mut() {
            inputs.push(s);
        }
        for (_, l) in &mut cams {
            inputs.push(l);
        }
        let mut missing = None;
        for l in inputs {
            let age_ms = l.poll().map_or(f64::INFINITY, |s| {
                now.saturating_sub(s.received_ns) as f64 / 1e6
            });
            if controller.is_stale(age_ms) {
                missing = Some(format!(
                    "{} is {} old",
                    l.what,
                    if age_ms.is_finite() {
                        format!("{age_ms:.0} ms")
                    } else {
                        "never seen".into()
                    }
                ));
                break;
            }
        }
        if let Some(why) = missing {
            if in_grace {
                continue;
            }
            return Ok(format!("stale input: {why}"));
        }
        let robot_state = decode_latest::<RobotState>(&state)?;
        let mut obs = Observation {
            robot_obs: taco_proto::conventions::robot_obs(&robot_state)
                .iter()
                .map(|&v| v as f32)
                .collect(),
            scene_obs: Vec::new(),
            images: Vec::new(),
        };
        if let Some(s) = &scene {
            let sc = decode_latest::<SceneState>(s)?;
            obs.scene_obs = taco_proto::conventions::scene_obs(&sc)
                .1
                .iter()
                .map(|&v| v as f32)
                .collect();
        }
        for (spec, l) in &cams {
            let sample = l
                .last
                .as_ref()
                .ok_or_else(|| ServeError::Usage("camera vanished".into()))?;
            let img = goals::fit_wire_image(&sample.encoding, &sample.payload.to_bytes(), spec)
                .map_err(|source| ServeError::Frame {
                    what: l.what.clone(),
                    source,
                })?;
            obs.images.push(img);
        }
        let request = ActRequest {
            session_id: session.clone(),
            stamp_ns: now,
            seq: steps,
            observation: obs,
            goal: if first { Some(goal_obs.clone()) } else { None },
        };
        first = false;
        let answer = tokio::select! {
            _ = stop.changed() => return Ok(format!("stopped after {steps} steps")),
            a = ctx.handle.act(Pending { request, received_ns: now }) => a,
        };
        let reply = match answer {
            Ok(r) => r,
            Err(e) => return Ok(format!("the model refused the input: {}", e.message)),
        };
        if reply.checkpoint_id != info.checkpoint_id {
            // A swap: go on only if the new checkpoint reads and acts the same way.
            let now_info = ctx
                .info
                .lock()
                .map(|i| i.clone())
                .unwrap_or_else(|_| info.clone());
            let same = now_info.cameras == info.cameras
                && now_info.scene_obs_dim == info.scene_obs_dim
                && now_info.action == info.action
                && now_info.rate_hz == info.rate_hz;
            if !same {
                return Ok(format!(
                    "checkpoint swapped to {} with other inputs or actions",
                    reply.checkpoint_id
                ));
            }
            info.checkpoint_id = reply.checkpoint_id.clone();
        }
        if *stop.borrow() {
            return Ok(format!("stopped after {steps} steps"));
        }
        let cmd = match controller.command(&reply.action, &robot_state.base_from_tcp, now_ns()) {
            Ok(c) => c,
            Err(e) => return Ok(format!("measured pose refused: {e}")),
        };
        cmd_pub.put(&cmd).await?;
        steps += 1;
    }
}

pub(super) fn decode_latest<M: WireMessage>(l: &Latest) -> Result<M, ServeError> {
    let s = l
        .last
        .as_ref()
        .ok_or_else(|| ServeError::Usage(format!("no {} yet", l.what)))?;
    taco_proto::decode::<M>(&s.encoding, &s.payload.to_bytes()).map_err(|source| {
        ServeError::Decode {
            what: l.what.clone(),
            source,
        }
    })
}
