//! franka-sim (PyPI, the libfranka network protocol on MuJoCo) as the demo and the robot
//! benchmark start it: from `.venv-franka` (`make setup`), headless, on its fixed loopback
//! ports, with the offline models in `robot/franka-sim/`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use anyhow::{Context as _, ensure};

/// The checkout holding `.venv-franka` and `robot/franka-sim`: the working directory or one
/// of its parents (tests run in a crate's folder).
pub fn checkout() -> Option<PathBuf> {
    let cwd = std::env::current_dir().ok()?;
    cwd.ancestors()
        .find(|d| d.join("robot/franka-sim").is_dir())
        .map(Path::to_path_buf)
}

/// Whether franka-sim is installed in this checkout.
pub fn installed() -> Option<PathBuf> {
    checkout().filter(|root| root.join(".venv-franka/bin/run-franka-sim-server").exists())
}

/// A running franka-sim server; killed when dropped.
pub struct FrankaSim(Child);

impl FrankaSim {
    /// Starts the server (with the co-located gripper unless `no_gripper`) and waits for a real
    /// handshake (`franka-sim-check`).
    pub fn start(root: &Path, no_gripper: bool) -> anyhow::Result<Self> {
        let bin = root.join(".venv-franka/bin");
        ensure!(
            bin.join("run-franka-sim-server").exists(),
            "franka-sim is not installed in {}: run `make setup`",
            bin.display()
        );
        let models = root.join("robot/franka-sim");
        let mut cmd = Command::new(bin.join("run-franka-sim-server"));
        cmd.env("FR3_MJCF", models.join("fr3v2_nomesh.xml"))
            .env("FRANKA_HAND_MJCF", models.join("hand_nomesh.xml"))
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        if no_gripper {
            cmd.arg("--no-gripper");
        }
        let sim = Self(cmd.spawn().context("starting franka-sim")?);
        let ready = Command::new(bin.join("franka-sim-check"))
            .args(["--host", "127.0.0.1", "--timeout", "60"])
            .output()
            .context("running franka-sim-check")?;
        ensure!(ready.status.success(), "franka-sim never became ready");
        Ok(sim)
    }

    pub fn pid(&self) -> u32 {
        self.0.id()
    }
}

impl Drop for FrankaSim {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
