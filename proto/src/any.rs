//! Decoding without knowing the type in advance: the collector, the dashboard and tools see
//! `(encoding, bytes)` and need a typed message or a typed error.

use crate::camera::{CameraCalibration, CompressedImage, FrameTransform, RawImage};
use crate::collector::{
    CollectorStatus, CurationEdit, DatasetCatalog, DatasetManifest, EpisodeEvent, FileRange,
};
use crate::derived::DerivedStep;
use crate::error::{DecodeError, EncodeError};
use crate::policy::{
    ActReply, ActRequest, CheckpointAnnouncement, ErrorReply, PolicyControl, PolicyInfo,
    PolicyStatus,
};
use crate::robot::{EeCommand, RobotState, RobotStatus};
use crate::scene::SceneState;
use crate::teleop::{TeleopEvent, TeleopStatus, VrControllerState};
use crate::wire::{Schema, WireMessage};

macro_rules! any_message {
    ($($variant:ident),* $(,)?) => {
        /// Any message of the protocol.
        #[derive(Debug, Clone, PartialEq)]
        #[non_exhaustive]
        pub enum AnyMessage {
            $($variant($variant),)*
        }

        impl AnyMessage {
            /// Schema name of the message, e.g. `taco.RobotState`.
            pub fn name(&self) -> &'static str {
                match self {
                    $(AnyMessage::$variant(_) => <$variant as WireMessage>::NAME,)*
                }
            }

            /// Zenoh encoding string of the message.
            pub fn encoding(&self) -> &'static str {
                match self {
                    $(AnyMessage::$variant(_) => <$variant as WireMessage>::ENCODING,)*
                }
            }

            /// QoS class of the message.
            pub fn qos(&self) -> crate::wire::Qos {
                match self {
                    $(AnyMessage::$variant(_) => <$variant as WireMessage>::QOS,)*
                }
            }

            /// Encodes the message through its type's [`WireMessage::encode`].
            pub fn encode(&self) -> Result<Vec<u8>, EncodeError> {
                match self {
                    $(AnyMessage::$variant(m) => m.encode(),)*
                }
            }
        }

        /// Decodes a payload by its encoding string.
        pub fn decode_any(encoding: &str, bytes: &[u8]) -> Result<AnyMessage, DecodeError> {
            $(
                if encoding == <$variant as WireMessage>::ENCODING {
                    return <$variant as WireMessage>::decode(bytes).map(AnyMessage::$variant);
                }
            )*
            Err(DecodeError::UnknownEncoding(encoding.to_owned()))
        }

        /// The schema of every message, for MCAP files and schema exports.
        pub fn all_schemas() -> Vec<(&'static str, Schema)> {
            vec![$((<$variant as WireMessage>::ENCODING, <$variant as WireMessage>::schema()),)*]
        }
    };
}

any_message!(
    VrControllerState,
    TeleopStatus,
    TeleopEvent,
    EeCommand,
    RobotState,
    RobotStatus,
    RawImage,
    CompressedImage,
    CameraCalibration,
    FrameTransform,
    SceneState,
    CollectorStatus,
    EpisodeEvent,
    DatasetCatalog,
    DatasetManifest,
    FileRange,
    CurationEdit,
    DerivedStep,
    PolicyControl,
    PolicyInfo,
    ActRequest,
    ActReply,
    PolicyStatus,
    ErrorReply,
    CheckpointAnnouncement,
);
