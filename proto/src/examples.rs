//! A valid instance of every message, for tests, benchmarks and the schema docs. Values are
//! plausible for the play table (TCP above the table, gripper half open) but carry no meaning.

use std::collections::BTreeMap;

use crate::any::AnyMessage;
use crate::camera::{
    CameraCalibration, CompressedImage, FrameTransform, Quaternion, RawImage, Timestamp, Vector3,
};
use crate::collector::{
    CatalogEntry, CollectorStatus, CurationEdit, DatasetCatalog, DatasetManifest, EpisodeEvent,
    EpisodeEventKind, EpisodeSummary, FileRange, LiveCadence, ManifestFile,
};
use crate::derived::DerivedStep;
use crate::policy::{
    ActReply, ActRequest, ActionSpec, Blob, CameraSpec, CheckpointAnnouncement, ErrorCode,
    ErrorReply, Goal, ImageFrame, Observation, PolicyCommand, PolicyControl, PolicyInfo,
    PolicyStatus, ServerTiming,
};
use crate::robot::{
    CommandSource, ControlLoopFigures, EeCommand, Pose, RobotCommandCounters, RobotMode,
    RobotState, RobotStatus,
};
use crate::scene::{JointState, LightState, ObjectState, SceneState};
use crate::teleop::{
    SafetyCounters, TeleopEvent, TeleopEventKind, TeleopState, TeleopStatus, VrControllerState,
};

const STAMP_NS: u64 = 1_797_206_399_000_000_000;

pub fn tcp_pose() -> Pose {
    // Pointing down: 180° about x.
    Pose {
        pos_m: [0.45, 0.0, 0.25],
        quat_xyzw: [1.0, 0.0, 0.0, 0.0],
    }
}

pub fn vr_controller() -> VrControllerState {
    VrControllerState {
        stamp_ns: STAMP_NS,
        seq: 42,
        tracking_from_controller: Pose {
            pos_m: [0.1, 1.2, -0.3],
            quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        },
        tracking_valid: true,
        grip: true,
        menu: false,
        trigger: 0.25,
        trackpad: [0.0, -0.5],
        trackpad_pressed: false,
    }
}

pub fn robot_state() -> RobotState {
    RobotState {
        stamp_ns: STAMP_NS,
        seq: 7,
        base_from_tcp: tcp_pose(),
        gripper_width_m: 0.04,
        joint_positions_rad: [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8],
        gripper_action: -1,
    }
}

pub fn ee_command() -> EeCommand {
    EeCommand {
        stamp_ns: STAMP_NS,
        seq: 8,
        base_from_tcp: tcp_pose(),
        gripper_action: 1,
        source: CommandSource::Teleop,
    }
}

/// A `width`×`height` rgb8 image with a gradient.
pub fn raw_rgb(width: u32, height: u32) -> RawImage {
    let data: Vec<u8> = (0..width * height * 3).map(|i| (i % 251) as u8).collect();
    RawImage {
        timestamp: Some(Timestamp::new(1_797_206_399, 5)),
        frame_id: "static_camera".into(),
        width,
        height,
        encoding: "rgb8".into(),
        step: width * 3,
        data: data.into(),
    }
}

/// A `width`×`height` 16UC1 depth image in millimetres.
pub fn raw_depth(width: u32, height: u32) -> RawImage {
    let data: Vec<u8> = (0..width * height)
        .flat_map(|i| (500 + (i % 700) as u16).to_le_bytes())
        .collect();
    RawImage {
        timestamp: Some(Timestamp::new(1_797_206_399, 5)),
        frame_id: "static_camera".into(),
        width,
        height,
        encoding: "16UC1".into(),
        step: width * 2,
        data: data.into(),
    }
}

/// `len` pseudo-random bytes (xorshift from `seed`): as incompressible as a JPEG, for tests
/// and benchmarks of compression and throughput.
pub fn incompressible_bytes(len: usize, seed: u64) -> Vec<u8> {
    let mut x = seed | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

pub fn compressed_image() -> CompressedImage {
    CompressedImage {
        timestamp: Some(Timestamp::new(1_797_206_399, 5)),
        frame_id: "gripper_camera".into(),
        // A JPEG's start and end markers: enough for the wire, which does not decode images.
        data: vec![0xFF, 0xD8, 0xFF, 0xE0, 0xFF, 0xD9].into(),
        format: "jpeg".into(),
    }
}

pub fn camera_calibration() -> CameraCalibration {
    CameraCalibration {
        timestamp: Some(Timestamp::new(1_797_206_399, 0)),
        frame_id: "static_camera".into(),
        width: 200,
        height: 150,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![180.0, 0.0, 100.0, 0.0, 180.0, 75.0, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            180.0, 0.0, 100.0, 0.0, 0.0, 180.0, 75.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

pub fn camera_extrinsics() -> FrameTransform {
    FrameTransform {
        timestamp: Some(Timestamp::new(1_797_206_399, 0)),
        parent_frame_id: "base".into(),
        child_frame_id: "static_optical".into(),
        translation: Some(Vector3 {
            x: -0.1,
            y: -0.6,
            z: 0.9,
        }),
        rotation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

pub fn robot_status() -> RobotStatus {
    RobotStatus {
        stamp_ns: STAMP_NS,
        seq: 21,
        driver: "franka".into(),
        mode: RobotMode::Following,
        last_error: None,
        counters: RobotCommandCounters {
            accepted: 1200,
            clamped_workspace: 3,
            ..RobotCommandCounters::default()
        },
        workspace_min_m: [0.2, -0.45, 0.0],
        workspace_max_m: [0.8, 0.45, 0.6],
        state_rate_hz: 30.0,
        late_ticks: 0,
        command_age_ms: Some(12.5),
        control_loop: Some(ControlLoopFigures {
            rate_hz: 1000.0,
            command_success_rate: Some(0.999),
            cycles: 40_000,
        }),
    }
}

pub fn teleop_status() -> TeleopStatus {
    TeleopStatus {
        stamp_ns: STAMP_NS,
        seq: 3,
        state: TeleopState::Engaged,
        calibration_id: Some("cal-20261213T235900Z".into()),
        recording: true,
        counters: SafetyCounters {
            step_clamps: 2,
            ..SafetyCounters::default()
        },
        input_age_ms: Some(4.5),
        message: None,
    }
}

pub fn teleop_event() -> TeleopEvent {
    TeleopEvent {
        stamp_ns: STAMP_NS,
        seq: 4,
        kind: TeleopEventKind::RecordStart,
        origin: "teleop".into(),
        detail: BTreeMap::from([("calibration_id".into(), "cal-20261213T235900Z".into())]),
    }
}

pub fn scene_state() -> SceneState {
    SceneState {
        stamp_ns: STAMP_NS,
        seq: 9,
        sim_time_ns: 1_000_000_000,
        base_from_tcp: tcp_pose(),
        gripper_width_m: 0.08,
        gripper_action: -1,
        arm_joints_rad: vec![0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8],
        objects: vec![ObjectState {
            name: "block_red".into(),
            base_from_object: Pose {
                pos_m: [0.5, 0.1, 0.02],
                quat_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
        }],
        joints: vec![JointState {
            name: "drawer".into(),
            position: 0.1,
        }],
        lights: vec![LightState {
            name: "led_red".into(),
            on: true,
        }],
        grasped: None,
    }
}

pub fn collector_status() -> CollectorStatus {
    CollectorStatus {
        stamp_ns: STAMP_NS,
        seq: 10,
        recording: true,
        dataset: "play".into(),
        episode_id: Some("20261213T235959Z-r1-0007".into()),
        queue_depths: BTreeMap::from([("taco/r1/camera/static/rgb".into(), 2)]),
        dropped: BTreeMap::new(),
        disk_free_bytes: Some(50 << 30),
        last_error: None,
        cadence: BTreeMap::from([(
            "taco/r1/camera/static/rgb".into(),
            LiveCadence {
                messages: 300,
                target_hz: Some(30.0),
                achieved_hz: 29.9,
                missing: 1,
                worst_gap_ms: 66.7,
            },
        )]),
        cadence_flags: Vec::new(),
    }
}

pub fn episode_event() -> EpisodeEvent {
    EpisodeEvent {
        stamp_ns: STAMP_NS,
        seq: 11,
        kind: EpisodeEventKind::Finalized,
        dataset: "play".into(),
        episode_id: "20261213T235959Z-r1-0007".into(),
        summary: Some(EpisodeSummary {
            duration_s: 93.4,
            message_count: 25_000,
            bytes: 400 << 20,
            incomplete: false,
            flags: vec![],
        }),
    }
}

pub fn dataset_catalog() -> DatasetCatalog {
    DatasetCatalog {
        dataset: "play".into(),
        episodes: vec![CatalogEntry {
            episode_id: "20261213T235959Z-r1-0007".into(),
            raw_bytes: 400 << 20,
            duration_s: Some(93.4),
            incomplete: false,
            excluded: false,
            derived_rates_hz: vec![15],
        }],
    }
}

pub fn dataset_manifest() -> DatasetManifest {
    DatasetManifest {
        dataset: "play".into(),
        files: vec![ManifestFile {
            path: "raw/20261213T235959Z-r1-0007.mcap".into(),
            bytes: 61_234_567,
            sha256: "1e3a8cc8ec76367036de221d46dc24dd7a5d848ecb5b93a2b393c58f6e7b3f99".into(),
        }],
    }
}

pub fn curation_edit() -> CurationEdit {
    CurationEdit {
        episode_id: "20261213T235959Z-r1-0007".into(),
        add_tags: vec!["pick".into()],
        success: Some(true),
        notes: Some("clean grasp".into()),
        ..CurationEdit::default()
    }
}

pub fn file_range() -> FileRange {
    FileRange {
        offset: 4 << 20,
        len: 4 << 20,
    }
}

pub fn derived_step() -> DerivedStep {
    DerivedStep {
        stamp_ns: STAMP_NS,
        seq: 4,
        robot_obs: vec![0.1; 15],
        scene_obs: vec![0.0, 0.05, 1.0],
        actions: vec![0.45, 0.0, 0.25, 3.1, 0.0, 0.0, -1.0],
        rel_actions_world: vec![0.5, -0.25, 0.0, 0.0, 0.0, 0.1, -1.0],
        rel_actions_gripper: vec![0.5, 0.25, 0.0, 0.0, 0.0, -0.1, -1.0],
        robot_state_stamp_ns: STAMP_NS,
        command_stamp_ns: Some(STAMP_NS - 22_000_000),
        scene_stamp_ns: Some(STAMP_NS),
        camera_alignment_ms: BTreeMap::from([("static/rgb".to_owned(), 0.0)]),
    }
}

pub fn policy_control() -> PolicyControl {
    PolicyControl {
        stamp_ns: STAMP_NS,
        seq: 12,
        command: PolicyCommand::Start {
            policy: "tacorl".into(),
            goal: Goal::EpisodeFrame {
                dataset: "play".into(),
                episode_id: "20261213T235959Z-r1-0007".into(),
                frame_index: 120,
            },
            timeout_s: Some(60.0),
        },
    }
}

pub fn policy_info() -> PolicyInfo {
    PolicyInfo {
        name: "tacorl".into(),
        model: "tacorl".into(),
        checkpoint_id: "tacorl-000100".into(),
        cameras: vec![
            CameraSpec {
                camera: "static".into(),
                encoding: "rgb8".into(),
                width: 200,
                height: 150,
            },
            CameraSpec {
                camera: "gripper".into(),
                encoding: "rgb8".into(),
                width: 200,
                height: 200,
            },
        ],
        robot_obs_dim: 15,
        scene_obs_dim: 0,
        action: ActionSpec {
            dim: 7,
            frame: "world".into(),
            pos_scale_m: 0.04,
            rot_scale_rad: 0.1,
        },
        rate_hz: 15.0,
        plan_duration_steps: 16,
    }
}

fn observation() -> Observation {
    Observation {
        robot_obs: vec![0.1; 15],
        scene_obs: Vec::new(),
        images: vec![ImageFrame {
            camera: "static".into(),
            encoding: "rgb8".into(),
            width: 4,
            height: 3,
            data: Blob(vec![128; 4 * 3 * 3]),
        }],
    }
}

pub fn act_request() -> ActRequest {
    ActRequest {
        session_id: "robot-r1-eval-3".into(),
        stamp_ns: STAMP_NS,
        seq: 13,
        observation: observation(),
        goal: Some(observation()),
    }
}

pub fn act_reply() -> ActReply {
    ActReply {
        session_id: "robot-r1-eval-3".into(),
        request_stamp_ns: STAMP_NS,
        request_seq: 13,
        action: [0.1, -0.2, 0.0, 0.0, 0.0, 0.05, 1.0],
        plan_id: 2,
        checkpoint_id: "tacorl-000100".into(),
        timing: ServerTiming {
            queue_ns: 20_000,
            preprocess_ns: 300_000,
            inference_ns: 4_000_000,
        },
    }
}

pub fn policy_status() -> PolicyStatus {
    PolicyStatus {
        stamp_ns: STAMP_NS,
        seq: 15,
        name: "tacorl".into(),
        model: "tacorl".into(),
        checkpoint_id: "tacorl-000100".into(),
        device: "cpu".into(),
        sessions: 2,
        closed_loop_robots: vec!["r1".into()],
        requests: 1200,
        errors: 1,
        swaps: 0,
        latency_p50_ms: 4.2,
        latency_p99_ms: 9.8,
        mean_batch: 1.6,
    }
}

pub fn error_reply() -> ErrorReply {
    ErrorReply {
        code: ErrorCode::WrongShape,
        message: "static image is 100×100, expected 200×150".into(),
    }
}

pub fn checkpoint_announcement() -> CheckpointAnnouncement {
    CheckpointAnnouncement {
        stamp_ns: STAMP_NS,
        seq: 14,
        name: "tacorl".into(),
        model: "tacorl".into(),
        checkpoint_id: "tacorl-000100".into(),
        size_bytes: 12 << 20,
        sha256: "ab".repeat(32),
    }
}

/// One example of every message type, in the order of [`AnyMessage`].
pub fn all() -> Vec<AnyMessage> {
    vec![
        AnyMessage::VrControllerState(vr_controller()),
        AnyMessage::TeleopStatus(teleop_status()),
        AnyMessage::TeleopEvent(teleop_event()),
        AnyMessage::EeCommand(ee_command()),
        AnyMessage::RobotState(robot_state()),
        AnyMessage::RobotStatus(robot_status()),
        AnyMessage::RawImage(raw_rgb(8, 6)),
        AnyMessage::CompressedImage(compressed_image()),
        AnyMessage::CameraCalibration(camera_calibration()),
        AnyMessage::FrameTransform(camera_extrinsics()),
        AnyMessage::SceneState(scene_state()),
        AnyMessage::CollectorStatus(collector_status()),
        AnyMessage::EpisodeEvent(episode_event()),
        AnyMessage::DatasetCatalog(dataset_catalog()),
        AnyMessage::DatasetManifest(dataset_manifest()),
        AnyMessage::FileRange(file_range()),
        AnyMessage::CurationEdit(curation_edit()),
        AnyMessage::DerivedStep(derived_step()),
        AnyMessage::PolicyControl(policy_control()),
        AnyMessage::PolicyInfo(policy_info()),
        AnyMessage::ActRequest(act_request()),
        AnyMessage::ActReply(act_reply()),
        AnyMessage::PolicyStatus(policy_status()),
        AnyMessage::ErrorReply(error_reply()),
        AnyMessage::CheckpointAnnouncement(checkpoint_announcement()),
    ]
}
