//! Any text as a ROS or OpenCV camera calibration: an error or a camera, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = sarmap_geometry::from_ros_yaml(text);
        let _ = sarmap_geometry::from_opencv_yaml(text);
    }
});
