//! Held-out play: the scripted operator playing on a seed nobody trains on, kept as one
//! complete scene state per policy step, the oracle's facts of each, and the commands of every
//! 30 Hz tick in between. A [`PlayRecorder`] can play on, so that a goal-set builder short of
//! cases extends the same log instead of starting over.

use taco_proto::EeCommand;
use taco_sim::fast::TICK_NS;
use taco_sim::operator::{Operator, OperatorConfig, VR_PERIOD_NS};
use taco_sim::oracle::Facts;
use taco_sim::scene::Scene;

/// The simulator's native rate.
pub const SIM_RATE_HZ: u32 = 30;

/// Held-out play: a state per policy step and the commands in between.
#[derive(Debug, Clone)]
pub struct PlayLog {
    pub rate_hz: u32,
    pub ticks_per_step: u32,
    pub states: Vec<taco_proto::SceneState>,
    pub facts: Vec<Facts>,
    /// `commands[i]`: the command (if any) applied before each tick from state i to i + 1.
    pub commands: Vec<Vec<Option<EeCommand>>>,
}

impl PlayLog {
    /// Simulated minutes the log covers.
    pub fn minutes(&self) -> f64 {
        self.commands.len() as f64 * f64::from(self.ticks_per_step) * TICK_NS as f64 / 60e9
    }
}

/// The operator and the scene, kept between calls so that play goes on where it stopped.
#[derive(Debug)]
pub struct PlayRecorder {
    scene: Scene,
    operator: Operator,
    tick: u64,
    pending: Vec<Option<EeCommand>>,
    log: PlayLog,
}

impl PlayRecorder {
    /// A recorder at the start of `seed`'s play, keeping a state every policy step at
    /// `rate_hz` (a divisor of 30).
    pub fn new(seed: u64, rate_hz: u32) -> Self {
        let ticks_per_step = (SIM_RATE_HZ / rate_hz.clamp(1, SIM_RATE_HZ)).max(1);
        let mut scene = Scene::default();
        let operator = Operator::new(
            OperatorConfig {
                seed,
                ..OperatorConfig::default()
            },
            &scene,
        );
        let log = PlayLog {
            rate_hz: SIM_RATE_HZ / ticks_per_step,
            ticks_per_step,
            states: vec![scene.snapshot(0)],
            facts: vec![Facts::of(&scene)],
            commands: Vec::new(),
        };
        Self {
            scene,
            operator,
            tick: 0,
            pending: Vec::with_capacity(ticks_per_step as usize),
            log,
        }
    }

    pub fn log(&self) -> &PlayLog {
        &self.log
    }

    pub fn into_log(self) -> PlayLog {
        self.log
    }

    /// Plays on until `minutes` of play in all (nothing when already there); `progress(done,
    /// total)` in ticks of this call after each tick. Playing 30 and then up to 60 minutes
    /// gives the same log as playing 60 at once.
    pub fn play_until(&mut self, minutes: f64, mut progress: impl FnMut(u64, u64)) {
        let until = (minutes.max(0.0) * 60.0 * 1e9 / TICK_NS as f64).round() as u64;
        let total = until.saturating_sub(self.tick);
        let tps = self.log.ticks_per_step as usize;
        for done in 0..total {
            let mut applied = None;
            for k in 0..3 {
                let stamp_ns = (self.tick * 3 + k) * VR_PERIOD_NS;
                let sample = self.operator.step(stamp_ns, &self.scene);
                if let Some(cmd) = sample.command.filter(|_| k == 2) {
                    // A target the arm refuses changes nothing; it is not replayed either.
                    if self.scene.command(&cmd).is_ok() {
                        applied = Some(cmd);
                    }
                }
            }
            self.pending.push(applied);
            self.scene.step(TICK_NS);
            self.tick += 1;
            if self.pending.len() == tps {
                self.log.commands.push(std::mem::take(&mut self.pending));
                let now = self.scene.sim_time_ns();
                self.log.states.push(self.scene.snapshot(now));
                self.log.facts.push(Facts::of(&self.scene));
            }
            progress(done + 1, total);
        }
    }
}

/// Plays `minutes` of the scripted operator with `seed`, keeping a state every policy step
/// at `rate_hz` (a divisor of 30). `progress(done, total)` after each tick.
pub fn record_play(
    seed: u64,
    minutes: f64,
    rate_hz: u32,
    progress: impl FnMut(u64, u64),
) -> PlayLog {
    let mut r = PlayRecorder::new(seed, rate_hz);
    r.play_until(minutes, progress);
    r.into_log()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn playing_on_gives_the_same_log_as_playing_at_once() {
        let once = record_play(3, 1.0, 15, |_, _| {});
        let mut r = PlayRecorder::new(3, 15);
        r.play_until(0.4, |_, _| {});
        r.play_until(0.3, |_, _| {}); // already past: nothing
        r.play_until(1.0, |_, _| {});
        let twice = r.into_log();
        assert_eq!(once.states, twice.states);
        assert_eq!(once.commands, twice.commands);
        assert_eq!(once.states.len(), 1 + 15 * 60);
        assert!((once.minutes() - 1.0).abs() < 1e-6, "{}", once.minutes());
    }
}
