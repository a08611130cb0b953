//! Any bytes as an NMEA sentence: an error or a sentence, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = sarmap_navigation::parse_sentence_bytes(data);
});
