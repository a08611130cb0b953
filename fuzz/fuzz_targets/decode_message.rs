//! Any bytes on any robot key, in either encoding or none: a refusal with a reason, never a
//! panic; what is accepted re-encodes and decodes to the same message.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sarmap_protocol::{Encoding, decode_message, encode_message};

/// The keys of the disaster-site mission the seeds come from (crates/eval/examples/fuzz_seeds.rs
/// writes each seed's index into this list in its first byte).
pub const KEYS: [&str; 10] = [
    "sarmap/@v1/disaster/drone/camera/gimbal",
    "sarmap/@v1/disaster/ugv/camera/front",
    "sarmap/@v1/disaster/drone/pose",
    "sarmap/@v1/disaster/ugv/pose",
    "sarmap/@v1/disaster/drone/detections/gimbal",
    "sarmap/@v1/disaster/ugv/detections/front",
    "sarmap/@v1/disaster/drone/marker/drop",
    "sarmap/@v1/disaster/drone/marker/range",
    "sarmap/@v1/disaster/ugv/marker/sighting/front",
    "sarmap/@v1/disaster/drone/marker/sighting/gimbal",
];

fuzz_target!(|data: &[u8]| {
    let Some((&sel, payload)) = data.split_first() else {
        return;
    };
    let key = KEYS[usize::from(sel & 15) % KEYS.len()];
    let encoding = match sel >> 6 {
        0 => None,
        1 => Some(Encoding::Json),
        _ => Some(Encoding::Cbor),
    };
    if let Ok((_, msg)) = decode_message(key, payload, encoding) {
        for e in [Encoding::Json, Encoding::Cbor] {
            let bytes = encode_message(&msg, e).expect("an accepted message encodes");
            let (_, again) = decode_message(key, &bytes, Some(e)).expect("and decodes again");
            assert_eq!(again, msg, "{e:?} round trip");
        }
    }
});
