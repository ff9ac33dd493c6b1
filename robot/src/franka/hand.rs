//! The Franka Hand on threads of its own: a gripper move or grasp blocks for as long as the
//! fingers travel (up to a second), so it never runs on the robot node's tick. One thread
//! executes the newest gripper action (edges only); another reads the width.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use franka::Gripper;

/// Finger speed for moves and grasps, m/s.
const SPEED_M_S: f64 = 0.1;
/// Grasp force, N.
const FORCE_N: f64 = 20.0;
/// Grasp tolerances wide enough that closing on anything, or nothing, counts as done.
const EPSILON_M: f64 = 0.1;
/// A width older than this is not reported.
const WIDTH_FRESH_FOR: Duration = Duration::from_secs(1);

#[derive(Debug, Default)]
struct Shared {
    width_m: Option<(f64, Instant)>,
    max_width_m: Option<f64>,
    error: Option<String>,
    stop: bool,
}

/// The hand's worker threads and what they report.
pub struct Hand {
    actions: Sender<i8>,
    shared: Arc<Mutex<Shared>>,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Hand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hand").finish_non_exhaustive()
    }
}

fn lock(shared: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Hand {
    /// Connects to the gripper server at `ip` and starts the threads.
    pub fn connect(ip: &str) -> Result<Self, franka::FrankaError> {
        let gripper = Arc::new(Gripper::new(ip)?);
        let shared = Arc::new(Mutex::new(Shared::default()));
        let (actions, rx) = mpsc::channel();
        let reader = {
            let (gripper, shared) = (Arc::clone(&gripper), Arc::clone(&shared));
            std::thread::Builder::new()
                .name("franka-hand-state".into())
                .spawn(move || read_widths(&gripper, &shared))
        };
        let commander = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("franka-hand-cmd".into())
                .spawn(move || execute(&gripper, &rx, &shared))
        };
        let mut threads = Vec::new();
        for t in [reader, commander] {
            match t {
                Ok(h) => threads.push(h),
                Err(e) => {
                    lock(&shared).error = Some(format!("cannot start a hand thread: {e}"));
                }
            }
        }
        Ok(Self {
            actions,
            shared,
            threads,
        })
    }

    /// Asks for `action` (+1 close, −1 open); the newest request wins.
    pub fn request(&self, action: i8) {
        // The commander gone means its error is already in `error`.
        let _ = self.actions.send(action);
    }

    /// The finger opening, when a fresh one is known.
    pub fn width_m(&self) -> Option<f64> {
        lock(&self.shared)
            .width_m
            .filter(|(_, at)| at.elapsed() < WIDTH_FRESH_FOR)
            .map(|(w, _)| w)
    }

    /// The last error the hand reported, with the gripper's own reason.
    pub fn error(&self) -> Option<String> {
        lock(&self.shared).error.clone()
    }
}

impl Drop for Hand {
    fn drop(&mut self) {
        lock(&self.shared).stop = true;
        // Closing the channel ends the commander; the reader ends on its next state.
        let (tx, _) = mpsc::channel();
        drop(std::mem::replace(&mut self.actions, tx));
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn read_widths(gripper: &Gripper, shared: &Mutex<Shared>) {
    loop {
        if lock(shared).stop {
            return;
        }
        match gripper.read_once() {
            Ok(state) => {
                let mut s = lock(shared);
                s.width_m = Some((state.width, Instant::now()));
                s.max_width_m = Some(state.max_width);
            }
            Err(e) => {
                lock(shared).error = Some(format!("gripper state: {e}"));
                std::thread::sleep(Duration::from_millis(500));
            }
        }
    }
}

fn execute(gripper: &Gripper, actions: &Receiver<i8>, shared: &Mutex<Shared>) {
    let mut done: Option<i8> = None;
    loop {
        let mut next = match actions.recv_timeout(Duration::from_millis(200)) {
            Ok(a) => a,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => return,
        };
        // Only the newest request matters.
        while let Ok(a) = actions.try_recv() {
            next = a;
        }
        if done == Some(next) {
            continue;
        }
        let result = if next > 0 {
            gripper.grasp(0.0, SPEED_M_S, FORCE_N, EPSILON_M, EPSILON_M)
        } else {
            let open_m = lock(shared)
                .max_width_m
                .filter(|w| *w > 0.0)
                .unwrap_or(0.08);
            gripper.move_gripper(open_m, SPEED_M_S)
        };
        match result {
            Ok(_) => done = Some(next),
            Err(e) => {
                tracing::warn!(action = next, error = %e, "franka hand command failed");
                lock(shared).error = Some(format!("gripper command: {e}"));
                // Tried; the next different request tries again.
                done = Some(next);
            }
        }
    }
}
