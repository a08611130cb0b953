//! Zenoh transport: session configuration, key expressions and typed publish/subscribe.
