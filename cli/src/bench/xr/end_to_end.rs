//! Part 2 of `taco bench xr`: a step of the controller through the bridge (or put on the bus
//! directly) until teleop's `robot/cmd` moves by it (see the parent module for what is timed).

use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use serde_json::{Value, json};
use taco_bus::{Bus, Delivery, RawSample, RawSubscriber};
use taco_proto::{EeCommand, TeleopState, TeleopStatus, WireMessage, now_ns};

use super::{E2E_WARMUP, Pad, Path, Rig, SAMPLE_PERIOD, STEP_M};

/// A tiny xorshift, so that the trials' phases do not depend on anything else.
fn next_rand(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}

/// x of a `robot/cmd` arrival.
fn cmd_x(s: &RawSample) -> Option<f64> {
    EeCommand::decode(&s.payload.to_bytes())
        .ok()
        .map(|c| c.base_from_tcp.pos_m[0])
}

/// The controller as teleop sees it in part 2, and the `robot/cmd`s that come back.
struct Drive<'a> {
    rig: &'a mut Rig,
    cmds: RawSubscriber,
    /// When the next sample is due.
    next: Instant,
    pad: Pad,
    /// x of the newest `robot/cmd`.
    last_x: f64,
}

impl Drive<'_> {
    /// Streams the pad on `path` at the sample rate (the first at `next`) until `until` or a
    /// `robot/cmd` whose x `want`s; returns the host time of the first send and that command.
    async fn stream(
        &mut self,
        path: Path,
        until: Instant,
        want: impl Fn(f64) -> bool,
    ) -> anyhow::Result<(Option<u64>, Option<RawSample>)> {
        let mut first = None;
        loop {
            let last_x = &mut self.last_x;
            let hit = self
                .rig
                .pump(&mut self.cmds, self.next.min(until), |s| {
                    cmd_x(s).is_some_and(|x| {
                        *last_x = x;
                        want(x)
                    })
                })
                .await?;
            if hit.is_some() || Instant::now() >= until {
                return Ok((first, hit));
            }
            let sent = self.rig.send(path, self.pad).await?;
            first.get_or_insert(sent);
            // After a stall, no catch-up burst (the link allows 8).
            self.next = (self.next + SAMPLE_PERIOD).max(Instant::now() - SAMPLE_PERIOD);
        }
    }
}

/// Part 2: (bridge ns, bare ns, lost per path, what sim and teleop said).
pub(super) async fn end_to_end(
    rig: &mut Rig,
    dash: &Bus,
    peer: &Bus,
    trials: usize,
) -> anyhow::Result<(Vec<u64>, Vec<u64>, [u64; 2], Value)> {
    let keys = peer.keys().clone();
    let cal_dir = tempfile::tempdir()?;
    taco_teleop::Calibration::from_gesture(
        keys.robot(),
        [0.0, 1.0, 0.0],
        [0.2, 1.0, 0.0],
        now_ns(),
    )?
    .save(cal_dir.path())?;
    let cmds = dash
        .raw_subscriber(&keys.robot_cmd(), Delivery::Queue(1024))
        .await?;
    let mut status = dash
        .raw_subscriber(&keys.teleop_status(), Delivery::Queue(64))
        .await?;
    let (stop, stopped) = tokio::sync::watch::channel(false);
    let until_stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let (bus, rx) = (peer.clone(), stopped.clone());
    let sim = tokio::spawn(async move {
        taco_sim::node::run(&bus, &taco_sim::node::SimArgs::default(), until_stopped(rx)).await
    });
    let teleop_args = taco_teleop::node::TeleopArgs {
        calibration_dir: cal_dir.path().to_owned(),
        ..Default::default()
    };
    let (bus, rx) = (peer.clone(), stopped);
    let teleop =
        tokio::spawn(
            async move { taco_teleop::node::run(&bus, &teleop_args, until_stopped(rx)).await },
        );

    let deadline = Instant::now() + Duration::from_secs(30);
    rig.pump(&mut status, deadline, |s| {
        TeleopStatus::decode(&s.payload.to_bytes()).is_ok_and(|m| m.state == TeleopState::Idle)
    })
    .await?
    .context("teleop did not report idle (calibrated) within 30 s")?;
    // Engage on the socket: unchanged samples, then the grip's press edge.
    let mut d = Drive {
        rig,
        cmds,
        next: Instant::now(),
        pad: Pad {
            x: 0.0,
            grip: false,
            trigger: 0.0,
        },
        last_x: f64::NAN,
    };
    let soon = |ms| Instant::now() + Duration::from_millis(ms);
    d.stream(Path::Bridge, soon(150), |_| false).await?;
    d.pad.grip = true;
    d.stream(Path::Bridge, soon(3000), |_| true)
        .await?
        .1
        .context("no robot/cmd within 3 s of the grip press (teleop did not engage)")?;
    let first_x = d.last_x;
    // Back and forth between 0 and two steps, away from the nearer x edge of the box.
    let sign = if first_x < 0.5 { 1.0 } else { -1.0 };
    let (mut times, mut lost) = ([Vec::new(), Vec::new()], [0u64; 2]);
    let mut rng = 0x9e37_79b9_7f4a_7c15u64;
    for k in 0..2 * trials + E2E_WARMUP {
        let path = if k % 2 == 0 { Path::Bridge } else { Path::Bare };
        let step = if (k / 2) % 2 == 0 { STEP_M } else { -STEP_M } * sign;
        // 4–12 unchanged samples, so that the step falls at any phase of teleop's timer.
        let hold = 4 + next_rand(&mut rng) % 9;
        let until = d.next + SAMPLE_PERIOD * hold as u32 - SAMPLE_PERIOD / 2;
        d.stream(path, until, |_| false).await?;
        d.pad.x += step;
        let expected = d.last_x + step;
        let (sent, got) = d
            .stream(path, soon(1000), |x| (x - expected).abs() < 2e-4)
            .await?;
        let i = usize::from(path == Path::Bare);
        match (sent, got) {
            (Some(sent), Some(s)) if k >= E2E_WARMUP => {
                times[i].push(s.received_ns.saturating_sub(sent));
            }
            (Some(_), Some(_)) => {}
            (None, Some(_)) => bail!("a robot/cmd reflected a step before it was sent"),
            (_, None) => lost[i] += 1,
        }
    }
    d.pad.grip = false;
    d.stream(Path::Bridge, soon(100), |_| false).await?;
    let _ = stop.send(true);
    let sim = tokio::time::timeout(Duration::from_secs(10), sim)
        .await
        .context("taco sim did not stop")???;
    let teleop = tokio::time::timeout(Duration::from_secs(10), teleop)
        .await
        .context("taco teleop did not stop")???;
    let facts = json!({
        "teleop": {"samples": teleop.samples, "malformed_samples": teleop.malformed_samples,
            "commands": teleop.commands,
            "events": teleop.events.iter().map(|(k, n)| (format!("{k:?}"), *n)).collect::<std::collections::BTreeMap<_, _>>()},
        "sim": {"ticks": sim.ticks, "late_ticks": sim.late_ticks,
            "commands_accepted": sim.commands_accepted, "commands_clamped": sim.commands_clamped,
            "commands_rejected": sim.commands_rejected},
        "engaged_at_x_m": first_x,
    });
    let [bridge, bare] = times;
    Ok((bridge, bare, lost, facts))
}
