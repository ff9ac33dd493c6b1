//! The decode path against everything a hostile or broken producer can send, and the
//! round trip of every message.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use taco_proto::{
    ActRequest, CameraCalibration, DecodeError, EeCommand, EncodeError, RawImage, RobotState,
    VrControllerState, WireMessage, all_schemas, decode, decode_any, examples,
};

#[test]
fn every_message_round_trips_through_its_encoding() {
    let all = examples::all();
    assert_eq!(
        all.len(),
        all_schemas().len(),
        "an example is missing for some message"
    );
    for msg in all {
        let bytes = msg
            .encode()
            .unwrap_or_else(|e| panic!("{}: {e}", msg.name()));
        let back =
            decode_any(msg.encoding(), &bytes).unwrap_or_else(|e| panic!("{}: {e}", msg.name()));
        assert_eq!(back, msg);
    }
}

#[test]
fn json_messages_round_trip_as_plain_json() {
    // What a Python bridge does: json.loads / json.dumps, no taco code.
    let state = examples::robot_state();
    let text = String::from_utf8(state.encode().unwrap()).unwrap();
    let value: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(value["base_from_tcp"]["pos_m"][0], 0.45);
    assert_eq!(value["gripper_action"], -1);
    let back: RobotState = serde_json::from_value(value).unwrap();
    assert_eq!(back, state);

    let control = serde_json::to_value(examples::policy_control()).unwrap();
    assert_eq!(control["command"], "start");
    assert_eq!(control["goal"]["kind"], "episode_frame");
}

#[test]
fn encodings_name_the_schema() {
    assert_eq!(RobotState::ENCODING, "application/json;taco.RobotState");
    assert_eq!(RawImage::ENCODING, "application/protobuf;foxglove.RawImage");
    assert_eq!(ActRequest::ENCODING, "application/cbor;taco.ActRequest");
    let mut names: Vec<_> = all_schemas().into_iter().map(|(enc, _)| enc).collect();
    let n = names.len();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), n, "two messages share an encoding");
}

#[test]
fn json_schemas_describe_the_examples() {
    for (msg, (encoding, schema)) in examples::all().into_iter().zip(all_schemas()) {
        assert_eq!(msg.encoding(), encoding);
        assert!(!schema.data.is_empty(), "{encoding}: empty schema");
        match schema.encoding {
            "jsonschema" => {
                let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                assert_eq!(
                    s["title"],
                    schema.name.trim_start_matches("taco."),
                    "{encoding}"
                );
                // Every required property exists in the example's JSON form.
                if encoding.starts_with("application/json") {
                    let example: serde_json::Value =
                        serde_json::from_slice(&msg.encode().unwrap()).unwrap();
                    for req in s["required"].as_array().into_iter().flatten() {
                        let field = req.as_str().unwrap();
                        assert!(
                            example.get(field).is_some(),
                            "{encoding}: example lacks {field}"
                        );
                    }
                }
            }
            "protobuf" => {
                assert!(schema.name.starts_with("foxglove."));
                // A FileDescriptorSet mentions its message name.
                let short = schema.name.trim_start_matches("foxglove.");
                assert!(
                    schema
                        .data
                        .windows(short.len())
                        .any(|w| w == short.as_bytes())
                );
            }
            other => panic!("{encoding}: unexpected schema encoding {other}"),
        }
    }
    let robot: serde_json::Value = serde_json::from_slice(&RobotState::schema().data).unwrap();
    let props = robot["properties"].as_object().unwrap();
    for field in [
        "stamp_ns",
        "seq",
        "base_from_tcp",
        "gripper_width_m",
        "joint_positions_rad",
    ] {
        assert!(props.contains_key(field), "RobotState schema lacks {field}");
    }
}

/// A small deterministic generator, so that the fuzz-like loops are reproducible.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 33
    }
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
}

#[test]
fn garbage_is_an_error_for_every_encoding() {
    let mut rng = Lcg(1);
    for (encoding, _) in all_schemas() {
        for len in [1usize, 2, 7, 64, 1000] {
            for _ in 0..50 {
                let bytes = rng.bytes(len);
                // Must not panic; random bytes may rarely form a valid tiny protobuf, which
                // validation then has to refuse or accept — either way no panic.
                let result = decode_any(encoding, &bytes);
                if !encoding.contains("protobuf") {
                    assert!(result.is_err(), "{encoding}: garbage {bytes:?} accepted");
                }
            }
        }
        assert!(matches!(
            decode_any(encoding, b""),
            Err(DecodeError::Empty { .. })
        ));
    }
}

#[test]
fn truncated_payloads_are_errors() {
    for msg in examples::all() {
        let bytes = msg.encode().unwrap();
        for cut in 1..bytes.len() {
            let result = decode_any(msg.encoding(), &bytes[..cut]);
            if msg.encoding().contains("protobuf") {
                // Protobuf has no framing: a prefix ending on a field boundary is a shorter
                // valid message, which validation may still accept. Anything else must fail.
                continue;
            }
            assert!(
                result.is_err(),
                "{}: prefix of {cut} bytes accepted",
                msg.name()
            );
        }
    }
    // JSON and CBOR report truncation as such.
    let json = examples::robot_state().encode().unwrap();
    assert!(matches!(
        decode::<RobotState>(RobotState::ENCODING, &json[..json.len() / 2]),
        Err(DecodeError::Truncated { .. })
    ));
    let cbor = examples::act_request().encode().unwrap();
    assert!(matches!(
        decode::<ActRequest>(ActRequest::ENCODING, &cbor[..cbor.len() - 3]),
        Err(DecodeError::Truncated { .. })
    ));
    // A raw image cut inside its pixel data is refused by the size invariant.
    let img = examples::raw_rgb(8, 6).encode().unwrap();
    assert!(matches!(
        RawImage::decode(&img[..img.len() - 10]),
        Err(DecodeError::Truncated { .. } | DecodeError::Invalid { .. })
    ));
}

#[test]
fn non_finite_numbers_are_refused_both_ways() {
    let mut cmd = examples::ee_command();
    cmd.base_from_tcp.pos_m[1] = f64::NAN;
    assert!(matches!(cmd.encode(), Err(EncodeError::Invalid { .. })));
    cmd.base_from_tcp.pos_m[1] = f64::INFINITY;
    assert!(matches!(cmd.encode(), Err(EncodeError::Invalid { .. })));

    // JSON spellings a non-taco producer might emit.
    let good = String::from_utf8(examples::ee_command().encode().unwrap()).unwrap();
    for bad in ["NaN", "Infinity", "-Infinity", "1e999", "null"] {
        let text = good.replacen("0.45", bad, 1);
        assert!(
            decode::<EeCommand>(EeCommand::ENCODING, text.as_bytes()).is_err(),
            "{bad} accepted"
        );
    }

    // A zero quaternion and an out-of-range trigger.
    let text = good.replacen("[1.0,0.0,0.0,0.0]", "[0.0,0.0,0.0,0.0]", 1);
    assert!(matches!(
        decode::<EeCommand>(EeCommand::ENCODING, text.as_bytes()),
        Err(DecodeError::Invalid { .. })
    ));
    let mut vr = examples::vr_controller();
    vr.trigger = 1.5;
    assert!(vr.encode().is_err());

    // CBOR carries NaN natively: a producer that bypasses our encoder is still refused.
    let mut req = examples::act_request();
    req.observation.robot_obs[3] = f32::NAN;
    let mut bytes = Vec::new();
    ciborium::into_writer(&req, &mut bytes).unwrap();
    let err = ActRequest::decode(&bytes).unwrap_err();
    assert!(matches!(err, DecodeError::Invalid { .. }), "{err}");
    assert!(
        err.to_string().contains("observation.robot_obs[3]"),
        "{err}"
    );

    // Protobuf doubles too.
    let mut cal = examples::camera_calibration();
    cal.k[0] = f64::NAN;
    let bytes = prost::Message::encode_to_vec(&cal);
    assert!(matches!(
        CameraCalibration::decode(&bytes),
        Err(DecodeError::Invalid { .. })
    ));
}

#[test]
fn wrong_encodings_and_schemas_are_refused() {
    let state = examples::robot_state().encode().unwrap();
    assert!(matches!(
        decode::<RobotState>("application/json;taco.EeCommand", &state),
        Err(DecodeError::WrongEncoding { .. })
    ));
    assert!(matches!(
        decode_any("text/plain", &state),
        Err(DecodeError::UnknownEncoding(_))
    ));
    assert!(matches!(
        decode_any("application/json", &state),
        Err(DecodeError::UnknownEncoding(_))
    ));
    // Right format, wrong schema: the bytes of one message sent under another's name.
    let cmd = examples::ee_command().encode().unwrap();
    assert!(matches!(
        RobotState::decode(&cmd),
        Err(DecodeError::Malformed { .. })
    ));
    assert!(matches!(
        VrControllerState::decode(&state),
        Err(DecodeError::Malformed { .. })
    ));
    // JSON where CBOR is expected, and CBOR trailing bytes.
    assert!(ActRequest::decode(&state).is_err());
    let mut cbor = examples::act_request().encode().unwrap();
    cbor.push(0);
    assert!(matches!(
        ActRequest::decode(&cbor),
        Err(DecodeError::Malformed { .. })
    ));
}

#[test]
fn oversized_payloads_are_refused_before_parsing() {
    let big = vec![b' '; RobotState::MAX_BYTES + 1];
    assert!(matches!(
        RobotState::decode(&big),
        Err(DecodeError::Oversized { .. })
    ));
    let big = vec![0u8; RawImage::MAX_BYTES + 1];
    assert!(matches!(
        RawImage::decode(&big),
        Err(DecodeError::Oversized { .. })
    ));
    let mut cat = examples::dataset_catalog();
    let entry = cat.episodes[0].clone();
    cat.episodes = vec![entry; 300_000];
    assert!(matches!(cat.encode(), Err(EncodeError::Oversized { .. })));
}

#[test]
fn raw_images_must_be_consistent() {
    let mut img = examples::raw_rgb(8, 6);
    img.step = 20; // < 8 × 3
    assert!(img.encode().is_err());
    let mut img = examples::raw_rgb(8, 6);
    img.encoding = "yuv411".into();
    assert!(img.encode().is_err());
    let mut img = examples::raw_depth(8, 6);
    img.height = 7;
    assert!(img.encode().is_err());
    let img = examples::raw_depth(200, 150);
    assert_eq!(RawImage::decode(&img.encode().unwrap()).unwrap(), img);
}

#[test]
fn any_message_names_match_their_encodings() {
    for msg in examples::all() {
        assert_eq!(
            msg.encoding().split_once(';').map(|(_, name)| name),
            Some(msg.name())
        );
    }
}

#[test]
fn floats_round_trip_bit_exactly() {
    // Snapshots must restore exactly (sim/scene → same pixels), so JSON floats may not lose a ULP.
    let mut state = examples::robot_state();
    state.base_from_tcp.quat_xyzw = [
        0.9987502603949663,
        -5.551115123125784e-17,
        0.04997916927067825,
        2.4286128663675304e-16,
    ];
    state.joint_positions_rad = [
        -1.4459382476541767e-8,
        0.1 + 0.2,
        1e-300,
        -2.047103983152767,
        5e-324,
        2.2177368546369505,
        0.7853981642222789,
    ];
    let back = RobotState::decode(&state.encode().unwrap()).unwrap();
    assert_eq!(back, state);
    for (a, b) in back
        .joint_positions_rad
        .iter()
        .zip(&state.joint_positions_rad)
    {
        assert_eq!(a.to_bits(), b.to_bits());
    }
}

#[test]
fn error_codes_are_named_as_serde_spells_them() {
    use taco_proto::ErrorCode;
    for code in [
        ErrorCode::BadRequest,
        ErrorCode::WrongShape,
        ErrorCode::NotFound,
        ErrorCode::NotReady,
        ErrorCode::Internal,
    ] {
        assert_eq!(serde_json::to_value(code).unwrap(), code.name());
    }
}
