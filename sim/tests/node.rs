//! `taco sim` as a Zenoh node on loopback: it publishes state, scene and both cameras, follows
//! commands, and survives malformed, invalid and out-of-workspace commands, counting each.

use std::time::Duration;

use taco_bus::{Bus, Delivery};
use taco_proto::{
    CameraCalibration, CommandSource, EeCommand, FrameTransform, Pose, RawImage, RobotState,
    SceneState, VrControllerState, WireMessage,
};
use taco_sim::node::{SimArgs, run};
use taco_sim::scene::down_with_yaw;

const WAIT: Duration = Duration::from_secs(20);

fn cmd(seq: u64, pos: [f64; 3], quat: [f64; 4]) -> EeCommand {
    EeCommand {
        stamp_ns: taco_proto::now_ns(),
        seq,
        base_from_tcp: Pose {
            pos_m: pos,
            quat_xyzw: quat,
        },
        gripper_action: -1,
        source: CommandSource::Policy,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn publishes_everything_follows_commands_and_counts_bad_ones() {
    let (sim_bus, client) = Bus::loopback_pair().await.unwrap();
    let keys = client.keys().clone();
    let mut states = client
        .subscriber::<RobotState>(&keys.robot_state(), Delivery::Latest)
        .await
        .unwrap();
    let mut scenes = client
        .subscriber::<SceneState>(&keys.sim_scene(), Delivery::Latest)
        .await
        .unwrap();
    let mut images = Vec::new();
    for cam in ["static", "gripper"] {
        images.push((
            cam,
            client
                .subscriber::<RawImage>(&keys.camera_rgb(cam).unwrap(), Delivery::Latest)
                .await
                .unwrap(),
            client
                .subscriber::<RawImage>(&keys.camera_depth(cam).unwrap(), Delivery::Latest)
                .await
                .unwrap(),
            client
                .subscriber::<CameraCalibration>(
                    &keys.camera_calibration(cam).unwrap(),
                    Delivery::Latest,
                )
                .await
                .unwrap(),
            client
                .subscriber::<FrameTransform>(
                    &keys.camera_extrinsics(cam).unwrap(),
                    Delivery::Latest,
                )
                .await
                .unwrap(),
        ));
    }
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let node = tokio::spawn(async move {
        let args = SimArgs::default();
        run(&sim_bus, &args, async {
            let _ = stop_rx.await;
        })
        .await
    });

    let first = tokio::time::timeout(WAIT, states.recv())
        .await
        .unwrap()
        .unwrap();
    let home = first.msg.base_from_tcp;
    let cmds = client
        .publisher::<EeCommand>(&keys.robot_cmd())
        .await
        .unwrap();
    assert!(cmds.wait_for_subscribers(WAIT).await.unwrap());
    // Garbage with the right encoding, a non-unit quaternion, a target far outside the box.
    cmds.put_encoded(b"{\"stamp_ns\": \"soon\"}".to_vec())
        .await
        .unwrap();
    cmds.put(&cmd(1, [0.5, 0.0, 0.3], [0.0, 0.0, 0.0, 3.0]))
        .await
        .unwrap();
    let q = down_with_yaw(0.0);
    let quat = [q.i, q.j, q.k, q.w];
    cmds.put(&cmd(2, [5.0, 0.0, 0.3], quat)).await.unwrap();
    // Then a reachable target: the robot goes there.
    let target = [0.45, 0.1, 0.2];
    cmds.put(&cmd(3, target, quat)).await.unwrap();
    let reached = tokio::time::timeout(WAIT, async {
        loop {
            let s = states.recv().await.unwrap().msg;
            let p = s.base_from_tcp.pos_m;
            let d: f64 = (0..3)
                .map(|i| (p[i] - target[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            if d < 2e-3 {
                return s;
            }
        }
    })
    .await
    .expect("the robot never reached the commanded target");
    assert_ne!(reached.base_from_tcp, home);

    let scene = tokio::time::timeout(WAIT, scenes.recv())
        .await
        .unwrap()
        .unwrap()
        .msg;
    assert_eq!(scene.objects.len(), 4);
    assert_eq!(scene.lights.len(), 3);
    for (cam, rgb, depth, cal, ext) in &mut images {
        let rgb = tokio::time::timeout(WAIT, rgb.recv())
            .await
            .unwrap()
            .unwrap()
            .msg;
        let depth = tokio::time::timeout(WAIT, depth.recv())
            .await
            .unwrap()
            .unwrap()
            .msg;
        let cal = tokio::time::timeout(WAIT, cal.recv())
            .await
            .unwrap()
            .unwrap()
            .msg;
        let ext = tokio::time::timeout(WAIT, ext.recv())
            .await
            .unwrap()
            .unwrap()
            .msg;
        let (h, w) = if *cam == "static" {
            (150, 200)
        } else {
            (200, 200)
        };
        assert_eq!(
            (rgb.height, rgb.width, rgb.encoding.as_str()),
            (h, w, "rgb8")
        );
        assert_eq!(
            (depth.height, depth.width, depth.encoding.as_str()),
            (h, w, "16UC1")
        );
        assert_eq!((cal.height, cal.width), (h, w));
        assert_eq!(ext.child_frame_id, format!("{cam}_optical"));
        assert_eq!(rgb.frame_id, ext.child_frame_id);
    }

    stop_tx.send(()).unwrap();
    let report = tokio::time::timeout(WAIT, node)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert!(report.ticks > 10);
    assert_eq!(report.commands_malformed, 1);
    assert_eq!(report.commands_rejected, 1);
    assert_eq!(report.commands_clamped, 1);
    assert_eq!(report.commands_accepted, 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_the_operator_it_streams_the_vr_controller() {
    let (sim_bus, client) = Bus::loopback_pair().await.unwrap();
    let mut vr = client
        .subscriber::<VrControllerState>(&client.keys().vr_controller(), Delivery::Queue(10_000))
        .await
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let args = SimArgs {
        operator: true,
        operator_commands: true,
        seed: 3,
        duration_s: Some(2.0),
        snapshot_dir: Some(dir.path().to_owned()),
        ..SimArgs::default()
    };
    let report = run(&sim_bus, &args, std::future::pending()).await.unwrap();
    assert!(
        report.vr_samples > 60,
        "{} samples in 2 s",
        report.vr_samples
    );
    let mut got = Vec::new();
    while let Some(s) = vr.try_recv() {
        got.push(s.msg);
    }
    assert!(
        got.len() as u64 > report.vr_samples / 2,
        "{} of {} arrived",
        got.len(),
        report.vr_samples
    );
    assert!(got.windows(2).all(|w| w[1].seq > w[0].seq));
    assert!(
        got.iter()
            .all(|s| VrControllerState::decode(&s.encode().unwrap()).is_ok())
    );
    for name in [
        "static_rgb.png",
        "static_depth.png",
        "gripper_rgb.png",
        "gripper_depth.png",
    ] {
        let bytes = std::fs::read(dir.path().join(name)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{name}");
    }
}
