//! Any text as a cyberzoo-foreign calibration file, detection stream or truth table: an error
//! with its line, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = sarmap_eval::parse_calib(text, "fuzz");
        let _ = sarmap_eval::parse_frames(text, "fuzz");
        let _ = sarmap_eval::parse_truth(text, "fuzz");
    }
});
