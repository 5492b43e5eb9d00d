//! qi values: the input is a signature text, a NUL, then the payload bytes. The signature parser and
//! the signature-driven value decoder both see outside input (a dynamic value carries its own
//! signature), as do the error-reply text and the metaObject reader on top of them.
#![no_main]

use libfuzzer_sys::fuzz_target;
use softgrasp_nao::client::{error_text, metaobject_sig, service_info_sig, MetaObject};
use softgrasp_nao::signature::Sig;
use softgrasp_nao::value::{decode_all, decode_prefix, encode};

fuzz_target!(|data: &[u8]| {
    let (sig_bytes, payload) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (&[][..], data),
    };
    let _ = error_text(payload);
    if let Ok(v) = decode_all(&metaobject_sig(), payload, "fuzz metaObject") {
        let _ = MetaObject::from_value(&v);
    }
    let _ = decode_all(&service_info_sig(), payload, "fuzz serviceInfo");
    let Ok(text) = std::str::from_utf8(sig_bytes) else {
        return;
    };
    let Ok(sig) = Sig::parse(text) else {
        return;
    };
    let _ = sig.min_wire_size();
    // A parsed signature prints back to text that parses to the same tree.
    let printed = sig.to_string();
    assert_eq!(
        Sig::parse(&printed).ok().as_ref(),
        Some(&sig),
        "signature {text:?} printed {printed:?}"
    );
    let _ = decode_prefix(&sig, payload);
    if let Ok(v) = decode_all(&sig, payload, "fuzz") {
        let mut out = Vec::new();
        let _ = encode(&sig, &v, &mut out);
    }
});
