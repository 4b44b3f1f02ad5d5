use super::super::*;
use proptest::prelude::*;

#[test]
fn field_table_loads_every_type() {
    assert_eq!(field_names().count(), 419);
    assert_eq!(field_type("actual_TCP_pose"), Some(FieldType::Vector6d));
    assert_eq!(field_type("safety_status_bits"), Some(FieldType::Uint32));
    assert_eq!(field_type("output_int_register_0"), Some(FieldType::Int32));
    assert_eq!(field_type("no_such_field"), None);
    assert!(is_input_field("input_double_register_3"));
    assert!(!is_input_field("actual_TCP_pose"));
}

fn round_trip(msg: Message<'_>, dir: Direction) {
    let mut buf = Vec::new();
    msg.encode(&mut buf).unwrap();
    let frame = next_frame(&buf).unwrap().unwrap();
    assert_eq!(frame.len, buf.len());
    assert_eq!(decode(&frame, dir).unwrap(), msg);
}

#[test]
fn every_message_round_trips() {
    use Direction::*;
    round_trip(Message::RequestProtocolVersion { version: 2 }, FromClient);
    round_trip(
        Message::ProtocolVersionReply { accepted: true },
        FromController,
    );
    round_trip(Message::GetUrControlVersion, FromClient);
    round_trip(
        Message::UrControlVersion {
            major: 5,
            minor: 15,
            bugfix: 2,
            build: 1234,
        },
        FromController,
    );
    round_trip(
        Message::TextMessage {
            message: "hello",
            source: "controller",
            level: 2,
        },
        FromController,
    );
    round_trip(
        Message::SetupOutputs {
            frequency: 500.0,
            variables: "timestamp,actual_TCP_pose",
        },
        FromClient,
    );
    round_trip(
        Message::SetupOutputsReply {
            recipe_id: 1,
            types: "DOUBLE,VECTOR6D",
        },
        FromController,
    );
    round_trip(
        Message::SetupInputs {
            variables: "input_double_register_0",
        },
        FromClient,
    );
    round_trip(
        Message::SetupInputsReply {
            recipe_id: 0,
            types: "IN_USE",
        },
        FromController,
    );
    round_trip(Message::Start, FromClient);
    round_trip(Message::StartReply { accepted: true }, FromController);
    round_trip(Message::Pause, FromClient);
    round_trip(Message::PauseReply { accepted: false }, FromController);
    round_trip(
        Message::DataPackage {
            recipe_id: 3,
            payload: &[1, 2, 3],
        },
        FromClient,
    );
}

#[test]
fn known_bytes_of_a_protocol_version_request() {
    let mut buf = Vec::new();
    Message::RequestProtocolVersion { version: 2 }
        .encode(&mut buf)
        .unwrap();
    assert_eq!(buf, [0x00, 0x05, b'V', 0x00, 0x02]);
}

#[test]
fn partial_buffers_ask_for_more() {
    let mut buf = Vec::new();
    Message::SetupOutputs {
        frequency: 500.0,
        variables: "timestamp",
    }
    .encode(&mut buf)
    .unwrap();
    for n in 0..buf.len() {
        assert_eq!(next_frame(&buf[..n]), Ok(None), "prefix of {n} bytes");
    }
}

#[test]
fn malformed_packages_name_type_and_offset() {
    // Version reply from the controller with no payload byte.
    let frame = next_frame(&[0, 3, b'V']).unwrap().unwrap();
    let e = decode(&frame, Direction::FromController).unwrap_err();
    assert_eq!(e.package, Some(PackageType::RequestProtocolVersion));
    assert_eq!(e.offset, 3);
    assert!(
        e.to_string()
            .contains("'V' (RTDE_REQUEST_PROTOCOL_VERSION) at byte offset 3"),
        "{e}"
    );

    let e = next_frame(&[0, 3, b'X']).unwrap_err();
    assert_eq!(e.kind, RtdeErrorKind::UnknownType(b'X'));
    assert_eq!(e.offset, 2);

    let e = next_frame(&[0, 1, b'U']).unwrap_err();
    assert_eq!(e.kind, RtdeErrorKind::BadSize(1));

    // Text message whose first string claims 10 bytes but has 2.
    let frame = next_frame(&[0, 6, b'M', 10, b'h', b'i']).unwrap().unwrap();
    let e = decode(&frame, Direction::FromController).unwrap_err();
    assert_eq!(e.offset, 4);
    assert!(matches!(
        e.kind,
        RtdeErrorKind::Truncated {
            needed: 10,
            available: 2
        }
    ));

    // Start reply with a trailing byte.
    let frame = next_frame(&[0, 5, b'S', 1, 9]).unwrap().unwrap();
    let e = decode(&frame, Direction::FromController).unwrap_err();
    assert_eq!(
        (e.offset, e.kind.clone()),
        (4, RtdeErrorKind::TrailingBytes(1))
    );
}

fn output_recipe() -> Recipe {
    Recipe::from_setup_reply(
        PackageType::SetupOutputs,
        1,
        "timestamp,actual_TCP_pose,runtime_state,safety_status_bits,output_int_register_0,",
        "DOUBLE,VECTOR6D,UINT32,UINT32,INT32",
    )
    .unwrap()
}

#[test]
fn data_package_round_trip_without_allocation_target_resize() {
    let recipe = output_recipe();
    assert_eq!(recipe.payload_len(), 8 + 48 + 4 + 4 + 4);
    let values = [
        Value::Double(12.5),
        Value::Vector6d([0.1, 0.2, 0.3, 3.1, 0.0, -0.1]),
        Value::Uint32(2),
        Value::Uint32(1 << 2),
        Value::Int32(-7),
    ];
    let mut buf = Vec::new();
    recipe.encode(&values, &mut buf).unwrap();
    let frame = next_frame(&buf).unwrap().unwrap();
    let Message::DataPackage { recipe_id, payload } =
        decode(&frame, Direction::FromController).unwrap()
    else {
        panic!("not a data package");
    };
    let mut out = recipe.zero_values();
    recipe.decode_into(recipe_id, payload, &mut out).unwrap();
    assert_eq!(out, values);
    assert_eq!(recipe.decode_field(payload, 4), Some(Value::Int32(-7)));
    assert_eq!(recipe.index_of("runtime_state"), Some(2));
}

#[test]
fn data_package_errors() {
    let recipe = output_recipe();
    let e = recipe
        .decode_into(2, &[0; 68], &mut recipe.zero_values())
        .unwrap_err();
    assert_eq!(
        e.kind,
        RtdeErrorKind::WrongRecipe {
            expected: 1,
            got: 2
        }
    );
    let e = recipe
        .decode_into(1, &[0; 20], &mut recipe.zero_values())
        .unwrap_err();
    assert_eq!(e.offset, 4);
    assert!(matches!(
        e.kind,
        RtdeErrorKind::Truncated {
            needed: 68,
            available: 20
        }
    ));
    let e = recipe
        .encode(&[Value::Bool(true)], &mut Vec::new())
        .unwrap_err();
    assert!(matches!(e.kind, RtdeErrorKind::TypeMismatch { .. }));
}

#[test]
fn setup_replies_with_not_found_or_in_use_name_the_variable() {
    let e = Recipe::from_setup_reply(
        PackageType::SetupInputs,
        0,
        "input_double_register_0,input_int_register_0",
        "DOUBLE,IN_USE",
    )
    .unwrap_err();
    assert_eq!(
        e.kind,
        RtdeErrorKind::Variable {
            name: "input_int_register_0".into(),
            answer: "IN_USE".into()
        }
    );
    let e = Recipe::from_setup_reply(PackageType::SetupOutputs, 1, "a,b", "DOUBLE").unwrap_err();
    assert!(matches!(
        e.kind,
        RtdeErrorKind::VariableCount {
            requested: 2,
            answered: 1
        }
    ));
}

#[test]
fn controller_side_answers_not_found() {
    let (types, recipe) = Recipe::answer_setup(1, "timestamp,bogus,actual_q,");
    assert_eq!(types, "DOUBLE,NOT_FOUND,VECTOR6D");
    assert!(recipe.is_none());
    let (types, recipe) = Recipe::answer_setup(1, "timestamp,actual_q");
    assert_eq!(types, "DOUBLE,VECTOR6D");
    assert_eq!(recipe.unwrap().payload_len(), 56);
}

proptest! {
    /// The decoder never panics on arbitrary bytes, in either direction, and any error it
    /// reports points inside the buffer.
    #[test]
    fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let mut rest = &bytes[..];
        let recipe = output_recipe();
        let mut values = recipe.zero_values();
        loop {
            match next_frame(rest) {
                Ok(Some(frame)) => {
                    for dir in [Direction::FromClient, Direction::FromController] {
                        match decode(&frame, dir) {
                            Ok(Message::DataPackage { recipe_id, payload }) => {
                                let _ = recipe.decode_into(recipe_id, payload, &mut values);
                            }
                            Ok(_) => {}
                            Err(e) => prop_assert!(e.offset <= frame.len),
                        }
                    }
                    rest = &rest[frame.len..];
                }
                Ok(None) => break,
                Err(e) => { prop_assert!(e.offset < rest.len()); break; }
            }
        }
    }

    /// Truncating a valid package anywhere is either "need more bytes" at the framing level or,
    /// with a lying size field, an error; never a panic or a wrong success.
    #[test]
    fn truncated_data_packages_are_errors(cut in 0usize..72, fake_size in any::<bool>()) {
        let recipe = output_recipe();
        let mut buf = Vec::new();
        recipe.encode(&recipe.zero_values(), &mut buf).unwrap();
        let mut short = buf[..cut.min(buf.len() - 1)].to_vec();
        if fake_size && short.len() >= 3 {
            let n = short.len() as u16;
            short[..2].copy_from_slice(&n.to_be_bytes());
            let frame = next_frame(&short).unwrap().unwrap();
            match decode(&frame, Direction::FromController) {
                Ok(Message::DataPackage { recipe_id, payload }) => {
                    prop_assert!(recipe.decode_into(recipe_id, payload, &mut recipe.zero_values()).is_err());
                }
                Ok(other) => prop_assert!(false, "decoded {other:?}"),
                Err(e) => prop_assert!(e.offset <= short.len()),
            }
        } else {
            prop_assert_eq!(next_frame(&short), Ok(None));
        }
    }

    #[test]
    fn values_round_trip(d in any::<f64>(), v in proptest::array::uniform6(any::<f64>()), u in any::<u32>(), i in any::<i32>()) {
        let recipe = output_recipe();
        let values = [Value::Double(d), Value::Vector6d(v), Value::Uint32(u), Value::Uint32(u ^ 1), Value::Int32(i)];
        let mut buf = Vec::new();
        recipe.encode(&values, &mut buf).unwrap();
        let frame = next_frame(&buf).unwrap().unwrap();
        let Ok(Message::DataPackage { recipe_id, payload }) = decode(&frame, Direction::FromController) else {
            return Err(TestCaseError::fail("not a data package"));
        };
        let mut out = recipe.zero_values();
        recipe.decode_into(recipe_id, payload, &mut out).unwrap();
        // Compare bit patterns so NaN payloads count too.
        let bits = |vals: &[Value]| -> Vec<u8> { let mut b = Vec::new(); for x in vals { x.encode(&mut b); } b };
        prop_assert_eq!(bits(&out), bits(&values));
    }
}
