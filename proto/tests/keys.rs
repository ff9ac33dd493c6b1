#![allow(clippy::unwrap_used)] // a test fails loudly by design

use taco_proto::{Keys, validate_id};

#[test]
fn robot_topics_follow_the_design() {
    let k = Keys::default();
    assert_eq!(k.vr_controller(), "taco/r1/vr/controller");
    assert_eq!(k.teleop_status(), "taco/r1/teleop/status");
    assert_eq!(k.teleop_event(), "taco/r1/teleop/event");
    assert_eq!(k.robot_cmd(), "taco/r1/robot/cmd");
    assert_eq!(k.robot_state(), "taco/r1/robot/state");
    assert_eq!(k.camera_rgb("static").unwrap(), "taco/r1/camera/static/rgb");
    assert_eq!(
        k.camera_depth("gripper").unwrap(),
        "taco/r1/camera/gripper/depth"
    );
    assert_eq!(
        k.camera_calibration("static").unwrap(),
        "taco/r1/camera/static/calibration"
    );
    assert_eq!(k.sim_scene(), "taco/r1/sim/scene");
    assert_eq!(k.collector_status(), "taco/r1/collector/status");
    assert_eq!(k.collector_episode(), "taco/r1/collector/episode");
    assert_eq!(k.policy_control(), "taco/r1/policy/control");
    assert_eq!(k.robot_all(), "taco/r1/**");
}

#[test]
fn shared_topics_follow_the_design() {
    let k = Keys::new("lab", "arm2").unwrap();
    assert_eq!(k.robot_state(), "lab/arm2/robot/state");
    assert_eq!(
        k.dataset("play", "catalog").unwrap(),
        "lab/datasets/play/catalog"
    );
    assert_eq!(
        k.dataset("play", "episodes/20261213T235959Z-r1-0007/raw")
            .unwrap(),
        "lab/datasets/play/episodes/20261213T235959Z-r1-0007/raw"
    );
    assert_eq!(k.dataset_all("play").unwrap(), "lab/datasets/play/**");
    assert_eq!(k.policy_info("tacorl").unwrap(), "lab/policies/tacorl/info");
    assert_eq!(k.policy_act("tacorl").unwrap(), "lab/policies/tacorl/act");
    assert_eq!(
        k.policy_status("tacorl").unwrap(),
        "lab/policies/tacorl/status"
    );
    assert_eq!(
        k.model_checkpoint("tacorl").unwrap(),
        "lab/models/tacorl/checkpoint"
    );
    assert_eq!(
        k.alive("collector", "r1").unwrap(),
        "lab/alive/collector/r1"
    );
    assert_eq!(k.for_robot("r9").unwrap().robot_cmd(), "lab/r9/robot/cmd");
}

#[test]
fn unsafe_ids_are_refused_with_a_reason() {
    for bad in [
        "",
        "a/b",
        "*",
        "r*",
        "r$1",
        "what?",
        "a#b",
        "r 1",
        "tab\t",
        "new\nline",
        "**",
    ] {
        let err = validate_id("robot", bad).unwrap_err();
        assert_eq!(err.kind, "robot");
        assert!(!err.to_string().is_empty());
        assert!(Keys::new("taco", bad).is_err(), "robot {bad:?} accepted");
        assert!(Keys::new(bad, "r1").is_err(), "namespace {bad:?} accepted");
        assert!(
            Keys::default().camera_rgb(bad).is_err(),
            "camera {bad:?} accepted"
        );
        assert!(
            Keys::default().policy_act(bad).is_err(),
            "policy {bad:?} accepted"
        );
        assert!(Keys::default().alive(bad, "x").is_err());
    }
    assert!(validate_id("robot", &"x".repeat(129)).is_err());
    assert!(
        Keys::default().dataset("play", "episodes/../x").is_ok(),
        "'..' is a plain segment in Zenoh"
    );
    assert!(Keys::default().dataset("play", "episodes//x").is_err());
    let err = Keys::new("taco", "r/1").unwrap_err();
    assert!(err.to_string().contains("'/'"), "{err}");
    for good in ["r1", "franka-left", "panda_2", "R.1", "ü"] {
        assert!(validate_id("robot", good).is_ok(), "{good:?} refused");
    }
}
