//! Tactile board frames: an arbitrary byte stream pushed into the streaming decoder in pieces whose
//! sizes the input's first bytes choose (a serial read returns whatever has arrived).
#![no_main]

use libfuzzer_sys::fuzz_target;
use softgrasp_tactile::protocol::{encode, Decoder, Message};

fuzz_target!(|data: &[u8]| {
    let (cuts, stream) = data.split_at(data.len().min(8));
    let mut decoder = Decoder::new();
    let mut rest = stream;
    let mut i = 0;
    while !rest.is_empty() {
        let piece = (cuts.get(i % cuts.len().max(1)).copied().unwrap_or(0) as usize % 64 + 1).min(rest.len());
        decoder.push(&rest[..piece]);
        rest = &rest[piece..];
        i += 1;
        while let Some(r) = decoder.next_frame() {
            if let Ok(frame) = r {
                // A decoded message re-encodes and decodes to itself.
                let bytes = encode(frame.seq, &frame.message);
                let mut d = Decoder::new();
                d.push(&bytes);
                match d.next_frame() {
                    Some(Ok(again)) => assert_eq!(again, frame),
                    other => panic!("re-encoded {frame:?} decoded as {other:?}"),
                }
            }
        }
        assert!(decoder.buffered() <= stream.len());
    }
    let _ = decoder.stats();
    // The payload parser on its own, for every frame type.
    if let Some((&kind, payload)) = stream.split_first() {
        let _ = Message::parse(kind, payload);
    }
});
