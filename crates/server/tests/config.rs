#![allow(clippy::unwrap_used)]
//! config/sarmap.toml documents the defaults: it must parse to exactly `ServerConfig::default()`.

use sarmap_server::{ConfigError, ServerConfig};
use std::path::Path;

#[test]
fn documented_config_is_the_default() {
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/sarmap.toml"
    ));
    let cfg = ServerConfig::load(path).unwrap();
    assert_eq!(cfg, ServerConfig::default());
}

#[test]
fn typos_and_bad_values_are_refused() {
    let p = Path::new("inline.toml");
    let e = ServerConfig::from_toml("misson = \"x\"", p).unwrap_err();
    assert!(matches!(e, ConfigError::Parse { .. }), "{e}");
    let e = ServerConfig::from_toml("mission = \"a/b\"", p).unwrap_err();
    assert!(
        matches!(e, ConfigError::Invalid { key: "mission", .. }),
        "{e}"
    );
    let e = ServerConfig::from_toml("[http]\nbind = \"localhost\"", p).unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::Invalid {
                key: "http.bind",
                ..
            }
        ),
        "{e}"
    );
    let e = ServerConfig::from_toml("[ingest]\nqueue_capacity = 0", p).unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::Invalid {
                key: "ingest.queue_capacity",
                ..
            }
        ),
        "{e}"
    );
    let cfg = ServerConfig::from_toml(
        "mission = \"m1\"\n[[robots]]\nid = \"d\"\nkind = \"drone\"",
        p,
    )
    .unwrap();
    assert_eq!(cfg.robots[0].id, "d");
}

#[test]
fn embedded_demo_is_valid() {
    let c = ServerConfig::embedded_demo();
    c.check().unwrap();
    assert!(c.demo.enabled);
    assert_eq!(c.robots.len(), 2);
}

/// Prints the `[fusion]` defaults (used to write config/sarmap.toml): `-- --ignored --nocapture`.
#[test]
#[ignore]
fn print_fusion_defaults() {
    println!(
        "{}",
        toml::to_string(&sarmap_fusion::FusionConfig::default()).unwrap()
    );
}
