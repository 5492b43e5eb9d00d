//! Decoder hardening: random and mutated bytes never panic, and no size field makes the decoder
//! allocate more than the input justifies.

use proptest::prelude::*;
use softgrasp_nao::client::{error_text, metaobject_sig, service_info_sig, MetaObject};
use softgrasp_nao::message::{FrameError, Message, HEADER_LEN, MAX_PAYLOAD};
use softgrasp_nao::signature::Sig;
use softgrasp_nao::value::decode_all;

fn signatures() -> Vec<Sig> {
    let mut v: Vec<Sig> = [
        "m",
        "[f]",
        "{sm}",
        "(mmf)",
        "(mb)",
        "[[m]]",
        "+[s]",
        "(sIsI[s]ss)",
        "{I[v]}",
    ]
    .iter()
    .map(|s| Sig::parse(s).unwrap())
    .collect();
    v.push(metaobject_sig());
    v.push(service_info_sig());
    v
}

fn metaobject_fixture() -> Vec<u8> {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/014-s2c-reply-s2-o1-a2.bin"
    );
    std::fs::read(p).unwrap()[HEADER_LEN..].to_vec()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, .. ProptestConfig::default() })]

    #[test]
    fn random_payloads_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        for sig in signatures() {
            let _ = decode_all(&sig, &bytes, "fuzz");
        }
        let _ = error_text(&bytes);
    }

    #[test]
    fn random_frames_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let _ = Message::from_bytes(&bytes);
        let mut framed = vec![0x42, 0xde, 0xad, 0x42];
        framed.extend_from_slice(&bytes);
        let _ = Message::from_bytes(&framed);
    }

    #[test]
    fn random_signatures_never_panic(text in "[vbcCwWiIlLfdsrom+#\\[\\]{}()<>,a-z]{0,40}") {
        if let Ok(sig) = Sig::parse(&text) {
            // What parses prints back to something that parses to the same tree.
            prop_assert_eq!(Sig::parse(&sig.to_string()).unwrap(), sig.clone());
            let _ = decode_all(&sig, &[1, 0, 0, 0, b'm', 0xff, 0xff, 0xff, 0xff], "fuzz");
        }
    }

    /// Mutations of a real metaObject reply (the most structured message) exercise deep paths.
    #[test]
    fn mutated_metaobject_never_panics(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut bytes = metaobject_fixture();
        for (i, b) in flips {
            let i = i.index(bytes.len());
            bytes[i] = b;
        }
        let sig = metaobject_sig();
        if let Ok(v) = decode_all(&sig, &bytes, "fuzz") {
            let _ = MetaObject::from_value(&v);
        }
        let _ = decode_all(&sig, &bytes[..cut.index(bytes.len())], "fuzz");
    }
}

#[test]
fn size_field_past_the_cap_is_refused_before_reading_the_payload() {
    let mut header = vec![0x42, 0xde, 0xad, 0x42, 1, 0, 0, 0];
    header.extend_from_slice(&(MAX_PAYLOAD + 1).to_le_bytes());
    header.extend_from_slice(&[0; 16]);
    match Message::from_bytes(&header) {
        Err(FrameError::TooLarge { size }) => assert_eq!(size, MAX_PAYLOAD + 1),
        other => panic!("expected TooLarge, got {other:?}"),
    }
    // Within the cap but longer than the stream: a clean I/O error, not a hang or a panic.
    let mut header = vec![0x42, 0xde, 0xad, 0x42, 1, 0, 0, 0];
    header.extend_from_slice(&MAX_PAYLOAD.to_le_bytes());
    header.extend_from_slice(&[0; 16]);
    assert!(matches!(Message::from_bytes(&header), Err(FrameError::Io(_))));
}

#[test]
fn list_count_larger_than_the_bytes_left_is_refused() {
    // A metaObject whose method map claims 2^31 entries, in 8 bytes.
    let bytes = [0, 0, 0, 0x80, 0, 0, 0, 0];
    let e = decode_all(&metaobject_sig(), &bytes, "metaObject")
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot fit"), "{e}");
}
