//! qi message framing: the 28-byte header and payload of a whole capture, and a stream of several
//! messages read one after another the way the client's reader thread reads a socket.
#![no_main]

use libfuzzer_sys::fuzz_target;
use softgrasp_nao::message::Message;

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = Message::from_bytes(data) {
        // What decodes encodes back to the same bytes (the header has no free bits we drop).
        if let Some(bytes) = m.to_bytes() {
            let again = Message::from_bytes(&bytes).expect("a re-encoded message decodes");
            assert_eq!(again.payload, m.payload);
        }
    }
    let mut r = data;
    for _ in 0..64 {
        if Message::read_from(&mut r).is_err() {
            break;
        }
    }
});
