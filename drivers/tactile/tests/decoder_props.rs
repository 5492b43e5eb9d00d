//! Property tests of the frame decoder: no panic on any input, and encode -> decode gives the message back
//! however the bytes are cut and whatever garbage comes before.

use proptest::prelude::*;
use softgrasp_tactile::protocol::{
    encode, Ack, AckStatus, BoardStatus, Decoder, ErrorReport, Message, PumpAction, PumpCommand, PumpStatus,
    TactileData, Version, CHANNELS, MAX_ERROR_TEXT, SYNC0,
};

fn message() -> impl Strategy<Value = Message> {
    let pump_action = prop_oneof![
        Just(PumpAction::Deflate),
        Just(PumpAction::Inflate),
        Just(PumpAction::Hold)
    ];
    let pump_status = prop_oneof![
        Just(PumpStatus::Idle),
        Just(PumpStatus::Inflating),
        Just(PumpStatus::Deflating),
        Just(PumpStatus::Holding)
    ];
    let ack_status = prop_oneof![
        Just(AckStatus::Ok),
        Just(AckStatus::Malformed),
        Just(AckStatus::UnknownType),
        Just(AckStatus::OutOfRange),
        Just(AckStatus::UnsupportedVersion),
        Just(AckStatus::NoSession)
    ];
    prop_oneof![
        (any::<u8>(), any::<u16>()).prop_map(|(protocol, watchdog_ms)| Message::Hello {
            protocol,
            watchdog_ms
        }),
        Just(Message::HostHeartbeat),
        any::<u8>().prop_map(|hz| Message::SetRate { hz }),
        (pump_action, any::<u16>(), any::<u16>()).prop_map(|(action, duration_ms, pressure_pa)| {
            Message::Pump(PumpCommand {
                action,
                duration_ms,
                pressure_pa,
            })
        }),
        (any::<[u8; 6]>(), any::<u16>()).prop_map(|(b, watchdog_ms)| Message::Version(Version {
            protocol: b[0],
            firmware: (b[1], b[2], b[3]),
            channels: b[4],
            max_rate_hz: b[5],
            watchdog_ms
        })),
        (any::<u32>(), pump_status, any::<u8>(), any::<u16>()).prop_map(
            |(uptime_ms, pump, inflation, pressure_pa)| {
                Message::BoardHeartbeat(BoardStatus {
                    uptime_ms,
                    pump,
                    inflation,
                    pressure_pa,
                })
            }
        ),
        (
            any::<u32>(),
            any::<u16>(),
            any::<[u16; CHANNELS]>(),
            any::<[u16; CHANNELS]>()
        )
            .prop_map(
                |(board_ms, touched, filtered, baseline)| Message::Tactile(TactileData {
                    board_ms,
                    touched,
                    filtered,
                    baseline
                })
            ),
        (any::<u16>(), any::<u8>(), ack_status).prop_map(|(acked_seq, acked_kind, status)| Message::Ack(
            Ack {
                acked_seq,
                acked_kind,
                status
            }
        )),
        (
            any::<u8>(),
            any::<u16>(),
            proptest::string::string_regex(&format!("[ -~]{{0,{MAX_ERROR_TEXT}}}")).unwrap()
        )
            .prop_map(|(code, detail, text)| Message::Error(ErrorReport { code, detail, text })),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn any_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600), cut in 1usize..64) {
        let mut d = Decoder::new();
        for chunk in bytes.chunks(cut) {
            d.push(chunk);
            while d.next_frame().is_some() {}
        }
        // Whatever is left is less than one frame, waiting for its end.
        prop_assert!(d.buffered() < softgrasp_tactile::protocol::MAX_FRAME);
        let s = d.stats();
        prop_assert!(s.garbage_bytes <= bytes.len() as u64);
    }

    #[test]
    fn sync_heavy_bytes_never_panic(bytes in proptest::collection::vec(prop_oneof![Just(0xA5u8), Just(0x5A), any::<u8>()], 0..400)) {
        let mut d = Decoder::new();
        d.push(&bytes);
        while d.next_frame().is_some() {}
    }

    #[test]
    fn encode_decode_round_trip(
        msgs in proptest::collection::vec((any::<u16>(), message()), 1..8),
        garbage in proptest::collection::vec(any::<u8>().prop_filter("no sync", |b| *b != SYNC0), 0..40),
        cut in 1usize..80,
    ) {
        let mut bytes = garbage.clone();
        for (seq, m) in &msgs {
            bytes.extend(encode(*seq, m));
        }
        let mut d = Decoder::new();
        let mut got = Vec::new();
        for chunk in bytes.chunks(cut) {
            d.push(chunk);
            while let Some(r) = d.next_frame() {
                let f = r.expect("clean frames decode");
                got.push((f.seq, f.message));
            }
        }
        prop_assert_eq!(got, msgs);
        prop_assert_eq!(d.stats().garbage_bytes, garbage.len() as u64);
        prop_assert_eq!(d.stats().corrupt, 0);
    }

    /// One flipped bit in a frame (sync, type, seq, payload or CRC): that frame is rejected (CRC-16 catches
    /// every 1-bit error) and the next, intact frame still decodes. The length byte is left out: a wrong
    /// length moves the CRC window, and then only the 1-in-65536 odds of CRC-16 protect the frame.
    #[test]
    fn a_flipped_bit_loses_only_its_frame(m in message(), next in message(), bit in 0usize..(72 * 8)) {
        let mut bad = encode(1, &m);
        let mut bit = bit % (bad.len() * 8);
        if bit / 8 == 2 {
            bit += 8;
        }
        bad[bit / 8] ^= 1 << (bit % 8);
        let mut bytes = bad;
        bytes.extend(encode(2, &next));
        // A false sync inside the bad frame may claim a length reaching past the good one; in a live stream
        // later bytes settle it, so some follow here too.
        bytes.extend([0u8; softgrasp_tactile::protocol::MAX_FRAME]);
        let mut d = Decoder::new();
        d.push(&bytes);
        let mut good = Vec::new();
        while let Some(r) = d.next_frame() {
            if let Ok(f) = r { good.push(f) }
        }
        prop_assert_eq!(good.len(), 1);
        prop_assert_eq!(good[0].seq, 2);
        prop_assert_eq!(&good[0].message, &next);
    }
}
