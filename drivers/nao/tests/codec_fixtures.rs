//! Byte-level tests of the codec against messages captured between the reference libqi client (PyPI `qi`
//! 3.1.5) and the peer (tests/nao_peer/capture.py wrote tests/fixtures/*.bin through a TCP proxy).

use softgrasp_nao::client::{error_text, metaobject_sig, service_info_sig, MetaObject};
use softgrasp_nao::message::{Address, Message, MessageType};
use softgrasp_nao::signature::Sig;
use softgrasp_nao::value::{decode_all, encode, Value};
use std::path::PathBuf;

fn fixture(prefix: &str) -> (String, Vec<u8>) {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"));
    let mut hits: Vec<_> = std::fs::read_dir(&dir)
        .expect("fixtures dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect();
    assert_eq!(hits.len(), 1, "one fixture named {prefix}*: {hits:?}");
    let name = hits.remove(0);
    let bytes = std::fs::read(dir.join(&name)).expect("read fixture");
    (name, bytes)
}

fn message(prefix: &str) -> Message {
    let (name, bytes) = fixture(prefix);
    let m = Message::from_bytes(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(
        m.to_bytes().unwrap(),
        bytes,
        "{name}: header + payload re-encode to the same bytes"
    );
    m
}

/// Decode `payload` as `sig`, and check that encoding the value gives the same bytes back.
fn round_trip(sig: &Sig, payload: &[u8], what: &str) -> Value {
    let v = decode_all(sig, payload, what).unwrap_or_else(|e| panic!("{what}: {e}"));
    let mut again = Vec::new();
    encode(sig, &v, &mut again).unwrap_or_else(|e| panic!("{what}: {e}"));
    assert_eq!(again, payload, "{what}: re-encoded bytes differ");
    v
}

#[test]
fn every_capture_frames_and_reframes() {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"));
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let path = e.unwrap().path();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            &bytes[..4],
            &[0x42, 0xde, 0xad, 0x42],
            "{}: magic is big-endian",
            path.display()
        );
        let m = Message::from_bytes(&bytes).unwrap();
        assert_eq!(m.version, 0);
        assert_eq!(m.to_bytes().unwrap(), bytes);
        n += 1;
    }
    assert!(n >= 20, "only {n} fixtures");
}

#[test]
fn authenticate_call_and_reply() {
    let call = message("001-c2s-call-s0-o0-a8");
    assert_eq!(call.kind, MessageType::Call);
    assert_eq!(
        call.address,
        Address {
            service: 0,
            object: 0,
            action: 8
        }
    );
    let caps_sig = Sig::parse("{sm}").unwrap();
    let caps = round_trip(&caps_sig, &call.payload, "authenticate call");
    assert_eq!(
        caps.get("RemoteCancelableCalls").and_then(Value::as_bool),
        Some(true)
    );
    assert_eq!(caps.get("MetaObjectCache").and_then(Value::as_bool), Some(false));

    let reply = message("002-s2c-reply-s0-o0-a8");
    assert_eq!(reply.kind, MessageType::Reply);
    assert_eq!(reply.id, call.id);
    let v = round_trip(&caps_sig, &reply.payload, "authenticate reply");
    assert_eq!(v.as_map().unwrap().len(), 7);
    // 3 = done: this ServiceDirectory needs no credentials.
    assert_eq!(v.get("__qi_auth_state").and_then(Value::as_u32), Some(3));
}

#[test]
fn service_directory_metaobject_and_service_lookup() {
    let mo = message("004-s2c-reply-s1-o1-a2");
    let v = round_trip(&metaobject_sig(), &mo.payload, "ServiceDirectory metaObject");
    let mo = MetaObject::from_value(&v).unwrap();
    let service = mo.methods.iter().find(|m| m.name == "service").unwrap();
    assert_eq!(service.id, 100);
    assert_eq!(service.parameters, "(s)");
    assert_eq!(service.returns, service_info_sig().to_string());

    let call = message("011-c2s-call-s1-o1-a100");
    let args = round_trip(&Sig::parse("(s)").unwrap(), &call.payload, "service() call");
    assert_eq!(args, Value::Tuple(vec![Value::String("ALMotion".into())]));
    // Our encoder writes the same call.
    let mut ours = Vec::new();
    encode(&Sig::parse("(s)").unwrap(), &args, &mut ours).unwrap();
    assert_eq!(
        Message::new(call.id, MessageType::Call, call.address, ours).to_bytes(),
        call.to_bytes()
    );

    let reply = message("012-s2c-reply-s1-o1-a100");
    let info = round_trip(&service_info_sig(), &reply.payload, "service() reply");
    let f = info.as_list().unwrap();
    assert_eq!(f[0].as_str(), Some("ALMotion"));
    assert_eq!(f[1].as_u32(), Some(2));
    assert!(f[4]
        .as_list()
        .unwrap()
        .iter()
        .any(|e| e.as_str().unwrap().starts_with("tcp://127.0.0.1:")));
}

#[test]
fn almotion_metaobject_lists_the_real_signatures() {
    let m = message("014-s2c-reply-s2-o1-a2");
    let v = round_trip(&metaobject_sig(), &m.payload, "ALMotion metaObject");
    let mo = MetaObject::from_value(&v).unwrap();
    for (name, params, ret) in [
        ("setAngles", "(mmf)", "v"),
        ("changeAngles", "(mmf)", "v"),
        ("getAngles", "(mb)", "[f]"),
        ("setStiffnesses", "(mm)", "v"),
        ("getStiffnesses", "(m)", "[f]"),
        ("stiffnessInterpolation", "(mmm)", "v"),
        ("angleInterpolationWithSpeed", "(mmf)", "v"),
        ("wakeUp", "()", "v"),
        ("rest", "()", "v"),
        ("robotIsWakeUp", "()", "b"),
    ] {
        mo.method("ALMotion", name, params, ret)
            .unwrap_or_else(|e| panic!("{e}"));
    }
    // The action ids in the capture are the ones the metaObject gave.
    assert_eq!(mo.method("ALMotion", "setAngles", "(mmf)", "v").unwrap(), 106);
    assert_eq!(mo.method("ALMotion", "getAngles", "(mb)", "[f]").unwrap(), 102);
}

#[test]
fn set_angles_call_matches_our_encoding() {
    let call = message("017-c2s-call-s2-o1-a106");
    let sig = Sig::parse("(mmf)").unwrap();
    let v = round_trip(&sig, &call.payload, "setAngles call");
    // The reference client sends Python lists as lists of dynamics: names `[m]` of strings, angles `[m]`
    // of doubles. Build the same value by hand and check our bytes equal libqi's.
    let dyn_list =
        |items: Vec<Value>| Value::Dynamic(Sig::List(Box::new(Sig::Dynamic)), Box::new(Value::List(items)));
    let dyn_double = |x: f64| Value::Dynamic(Sig::Double, Box::new(Value::Double(x)));
    let ours = Value::Tuple(vec![
        dyn_list(vec![
            Value::dyn_string("RShoulderPitch"),
            Value::dyn_string("RElbowRoll"),
        ]),
        dyn_list(vec![dyn_double(0.5), dyn_double(0.6)]),
        Value::Float(0.25),
    ]);
    assert_eq!(v, ours);
    let mut bytes = Vec::new();
    encode(&sig, &ours, &mut bytes).unwrap();
    assert_eq!(bytes, call.payload);
    let reply = message("018-s2c-reply-s2-o1-a106");
    assert_eq!(reply.kind, MessageType::Reply);
    assert!(reply.payload.is_empty(), "void reply");
}

#[test]
fn get_angles_and_stiffness_replies() {
    let call = message("019-c2s-call-s2-o1-a102");
    let args = round_trip(&Sig::parse("(mb)").unwrap(), &call.payload, "getAngles call");
    assert_eq!(
        args,
        Value::Tuple(vec![Value::dyn_string("RArm"), Value::Bool(true)])
    );
    let reply = message("020-s2c-reply-s2-o1-a102");
    let floats = Sig::parse("[f]").unwrap();
    let angles = round_trip(&floats, &reply.payload, "getAngles reply");
    // RArm is 6 joints (with RHand); the first is RShoulderPitch, at its rest angle 1.42 moving to 0.5.
    assert_eq!(angles.as_list().unwrap().len(), 6);
    let stiff = round_trip(
        &floats,
        &message("022-s2c-reply-s2-o1-a103").payload,
        "getStiffnesses reply",
    );
    assert!(stiff.as_list().unwrap().iter().all(|s| s.as_f64() == Some(1.0)));
}

#[test]
fn error_reply_is_a_dynamic_string() {
    let m = message("024-s2c-error-s2-o1-a106");
    assert_eq!(m.kind, MessageType::Error);
    let text = error_text(&m.payload);
    assert!(
        text.contains("unknown joint or chain name 'NoSuchJoint'"),
        "{text}"
    );
    round_trip(&Sig::Dynamic, &m.payload, "error payload");
}

#[test]
fn cancel_names_the_call_it_cancels() {
    let call = message("025-c2s-call-s2-o1-a102");
    let cancel = message("026-c2s-cancel-s2-o1-a0");
    assert_eq!(cancel.kind, MessageType::Cancel);
    assert_eq!((cancel.address.service, cancel.address.object), (2, 1));
    assert_eq!(cancel.payload, call.id.to_le_bytes());
    // Our client builds the same cancel message.
    let ours = Message::new(
        cancel.id,
        MessageType::Cancel,
        Address {
            action: 0,
            ..call.address
        },
        call.id.to_le_bytes().to_vec(),
    );
    assert_eq!(ours.to_bytes(), cancel.to_bytes());
}
