//! Camera and ground geometry: pinhole with distortion, homography, ray casting, uncertainty, WGS84 geodesy.
