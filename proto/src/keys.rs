//! Key expressions (DESIGN.md §4), built in one place so no service spells a topic by hand.
//!
//! Every id that becomes a key segment — namespace, robot, camera, dataset, policy, model,
//! service — is checked by [`validate_id`]: a `/` would add levels, `*` `$` `?` `#` are Zenoh
//! wildcard and selector syntax, and whitespace is never intended.

use crate::error::KeyError;

/// Longest id accepted, bytes.
pub const MAX_ID_LEN: usize = 128;

/// Checks that `id` is one safe key-expression segment.
pub fn validate_id(kind: &'static str, id: &str) -> Result<(), KeyError> {
    let err = |reason| {
        Err(KeyError {
            kind,
            id: id.to_owned(),
            reason,
        })
    };
    if id.is_empty() {
        return err("is empty");
    }
    if id.len() > MAX_ID_LEN {
        return err("is longer than 128 bytes");
    }
    if id.contains('/') {
        return err("contains '/', which would add key levels");
    }
    if id.contains(['*', '$', '?', '#']) {
        return err("contains one of * $ ? #, which are key-expression syntax");
    }
    if id.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return err("contains whitespace or control characters");
    }
    Ok(())
}

/// Builds the keys of one namespace and robot: `<namespace>/<robot>/...` for robot topics and
/// `<namespace>/datasets|policies|models|alive/...` for shared ones.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    namespace: String,
    robot: String,
}

impl Default for Keys {
    fn default() -> Self {
        Self {
            namespace: "taco".into(),
            robot: "r1".into(),
        }
    }
}

impl Keys {
    pub fn new(namespace: &str, robot: &str) -> Result<Self, KeyError> {
        validate_id("namespace", namespace)?;
        validate_id("robot", robot)?;
        Ok(Self {
            namespace: namespace.into(),
            robot: robot.into(),
        })
    }

    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }

    /// The same namespace, another robot.
    pub fn for_robot(&self, robot: &str) -> Result<Self, KeyError> {
        Self::new(&self.namespace, robot)
    }

    fn robot_key(&self, rest: &str) -> String {
        format!("{}/{}/{rest}", self.namespace, self.robot)
    }

    /// Every topic of this robot: `taco/r1/**`.
    pub fn robot_all(&self) -> String {
        self.robot_key("**")
    }

    pub fn vr_controller(&self) -> String {
        self.robot_key("vr/controller")
    }

    pub fn teleop_status(&self) -> String {
        self.robot_key("teleop/status")
    }

    pub fn teleop_event(&self) -> String {
        self.robot_key("teleop/event")
    }

    pub fn robot_cmd(&self) -> String {
        self.robot_key("robot/cmd")
    }

    pub fn robot_state(&self) -> String {
        self.robot_key("robot/state")
    }

    /// The robot node's health (`RobotStatus`).
    pub fn robot_status(&self) -> String {
        self.robot_key("robot/status")
    }

    pub fn camera_rgb(&self, camera: &str) -> Result<String, KeyError> {
        validate_id("camera", camera)?;
        Ok(self.robot_key(&format!("camera/{camera}/rgb")))
    }

    pub fn camera_depth(&self, camera: &str) -> Result<String, KeyError> {
        validate_id("camera", camera)?;
        Ok(self.robot_key(&format!("camera/{camera}/depth")))
    }

    pub fn camera_calibration(&self, camera: &str) -> Result<String, KeyError> {
        validate_id("camera", camera)?;
        Ok(self.robot_key(&format!("camera/{camera}/calibration")))
    }

    /// The camera's extrinsics (`foxglove.FrameTransform`, parent frame to optical frame).
    pub fn camera_extrinsics(&self, camera: &str) -> Result<String, KeyError> {
        validate_id("camera", camera)?;
        Ok(self.robot_key(&format!("camera/{camera}/extrinsics")))
    }

    /// A pose as `foxglove.FrameTransform` from the base frame to `child` (`tcp`, `target`,
    /// `controller`; see [`crate::frames`]): `taco/r1/tf/<child>`.
    pub fn transform(&self, child: &str) -> Result<String, KeyError> {
        validate_id("frame", child)?;
        Ok(self.robot_key(&format!("tf/{child}")))
    }

    pub fn sim_scene(&self) -> String {
        self.robot_key("sim/scene")
    }

    pub fn collector_status(&self) -> String {
        self.robot_key("collector/status")
    }

    pub fn collector_episode(&self) -> String {
        self.robot_key("collector/episode")
    }

    pub fn policy_control(&self) -> String {
        self.robot_key("policy/control")
    }

    /// `taco/datasets/<dataset>/<item>`, where `item` is one or more already-safe segments
    /// such as `catalog` or `episodes/<id>/raw`.
    pub fn dataset(&self, dataset: &str, item: &str) -> Result<String, KeyError> {
        validate_id("dataset", dataset)?;
        for segment in item.split('/') {
            validate_id("dataset item", segment)?;
        }
        Ok(format!("{}/datasets/{dataset}/{item}", self.namespace))
    }

    /// Everything the dataset service of `dataset` answers: `taco/datasets/<dataset>/**`.
    pub fn dataset_all(&self, dataset: &str) -> Result<String, KeyError> {
        validate_id("dataset", dataset)?;
        Ok(format!("{}/datasets/{dataset}/**", self.namespace))
    }

    /// Curation edits of `dataset`'s episodes, applied by its dataset service:
    /// `taco/curation/<dataset>` (outside `datasets/<dataset>/**`, whose queryable takes byte
    /// ranges).
    pub fn curation(&self, dataset: &str) -> Result<String, KeyError> {
        validate_id("dataset", dataset)?;
        Ok(format!("{}/curation/{dataset}", self.namespace))
    }

    pub fn policy_info(&self, policy: &str) -> Result<String, KeyError> {
        validate_id("policy", policy)?;
        Ok(format!("{}/policies/{policy}/info", self.namespace))
    }

    pub fn policy_act(&self, policy: &str) -> Result<String, KeyError> {
        validate_id("policy", policy)?;
        Ok(format!("{}/policies/{policy}/act", self.namespace))
    }

    /// The server's status, once a second.
    pub fn policy_status(&self, policy: &str) -> Result<String, KeyError> {
        validate_id("policy", policy)?;
        Ok(format!("{}/policies/{policy}/status", self.namespace))
    }

    pub fn model_checkpoint(&self, model: &str) -> Result<String, KeyError> {
        validate_id("model", model)?;
        Ok(format!("{}/models/{model}/checkpoint", self.namespace))
    }

    /// Liveliness token of one service instance: `taco/alive/<service>/<id>`.
    pub fn alive(&self, service: &str, id: &str) -> Result<String, KeyError> {
        validate_id("service", service)?;
        validate_id("instance", id)?;
        Ok(format!("{}/alive/{service}/{id}", self.namespace))
    }

    /// Every liveliness token of the namespace.
    pub fn alive_all(&self) -> String {
        format!("{}/alive/**", self.namespace)
    }
}
