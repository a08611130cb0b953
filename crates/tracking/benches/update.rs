//! Placeholder until the real bench lands.
fn main() {}
