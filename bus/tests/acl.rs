//! `configs/zenoh/router-tls-acl.json5` really keeps non-commanders off `robot/cmd`: an
//! in-process router loads the file (over plain TCP on loopback instead of TLS, with a
//! temporary password file), and the `web` user's command never reaches the robot while the
//! `teleop` user's does.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::path::PathBuf;
use std::time::Duration;

use taco_bus::{Bus, BusArgs, Delivery, Mode};
use taco_proto::{EeCommand, Keys, RobotState, examples};

async fn client(port: u16, user: &str) -> Bus {
    let args = BusArgs {
        mode: Some(Mode::Client),
        ..BusArgs::loopback(None, &[port])
    };
    let mut config = args.zenoh_config().unwrap();
    config
        .insert_json5("transport/auth/usrpwd/user", &format!("\"{user}\""))
        .unwrap();
    config
        .insert_json5("transport/auth/usrpwd/password", &format!("\"pw-{user}\""))
        .unwrap();
    Bus::from_session(zenoh::open(config).await.unwrap(), Keys::default())
}

#[tokio::test(flavor = "multi_thread")]
async fn only_commanders_may_put_robot_commands() {
    tokio::time::timeout(Duration::from_secs(30), async {
        let dir = tempfile::tempdir().unwrap();
        let users = dir.path().join("users.txt");
        let lines: Vec<String> = ["teleop", "policy", "robot", "collector", "web", "trainer"]
            .iter()
            .map(|u| format!("{u}:pw-{u}"))
            .collect();
        std::fs::write(&users, lines.join("\n")).unwrap();

        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let file =
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/zenoh/router-tls-acl.json5");
        let args = BusArgs {
            config_file: Some(file),
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..BusArgs::default()
        };
        let mut config = args.zenoh_config().unwrap();
        config
            .insert_json5(
                "transport/auth/usrpwd/dictionary_file",
                &format!("{:?}", users.display().to_string()),
            )
            .unwrap();
        let _router = zenoh::open(config).await.unwrap();

        let robot = client(port, "robot").await;
        let web = client(port, "web").await;
        let teleop = client(port, "teleop").await;
        let keys = Keys::default();
        let mut cmds = robot
            .subscriber::<EeCommand>(&keys.robot_cmd(), Delivery::Queue(64))
            .await
            .unwrap();
        let mut states = robot
            .subscriber::<RobotState>(&keys.robot_state(), Delivery::Queue(64))
            .await
            .unwrap();

        // The web user sends a command, then a state on an allowed key over the same link.
        let web_cmd = web.publisher::<EeCommand>(&keys.robot_cmd()).await.unwrap();
        let web_state = web
            .publisher::<RobotState>(&keys.robot_state())
            .await
            .unwrap();
        assert!(
            web_state
                .wait_for_subscribers(Duration::from_secs(10))
                .await
                .unwrap()
        );
        let mut cmd = examples::ee_command();
        cmd.seq = 666;
        web_cmd.put(&cmd).await.unwrap();
        web_state.put(&examples::robot_state()).await.unwrap();
        states.recv().await.unwrap();
        assert!(
            cmds.try_recv().is_none(),
            "the web user's command reached the robot"
        );

        // The teleop user's command goes through.
        let teleop_cmd = teleop
            .publisher::<EeCommand>(&keys.robot_cmd())
            .await
            .unwrap();
        assert!(
            teleop_cmd
                .wait_for_subscribers(Duration::from_secs(10))
                .await
                .unwrap()
        );
        cmd.seq = 1;
        teleop_cmd.put(&cmd).await.unwrap();
        let got = cmds.recv().await.unwrap();
        assert_eq!(got.msg.seq, 1);
    })
    .await
    .expect("test timed out");
}
