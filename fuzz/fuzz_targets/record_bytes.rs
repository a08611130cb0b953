//! Any bytes as an MCAP recording: an error or records, never a panic; each record decodes or
//! is refused.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(records) = sarmap_record::read_bytes(data) {
        let _ = sarmap_record::decode_all(&records);
    }
});
