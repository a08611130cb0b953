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
fn server_keys_written_in_fusion_are_refused_with_their_place() {
    // `FusionConfig` has these keys, so `[fusion]` parsed them; before 2026-12-16 the server then
    // overwrote them with its own keys, silently.
    let p = Path::new("inline.toml");
    for (text, written, place) in [
        ("[fusion]\nmission = \"m2\"", "fusion.mission", "mission"),
        (
            "[fusion]\norigin = { lat_deg = 52.0, lon_deg = 4.37, alt_m = 0.0 }",
            "fusion.origin",
            "origin",
        ),
        (
            "[[fusion.robots]]\nid = \"ugv\"\nkind = \"ground\"",
            "fusion.robots",
            "robots",
        ),
        // Equal to the default: refused all the same, it is still the wrong place.
        ("[fusion]\nrobots = []", "fusion.robots", "robots"),
        (
            "[fusion]\naccept_unknown_robots = true",
            "fusion.accept_unknown_robots",
            "ingest.accept_unknown_robots",
        ),
    ] {
        let e = ServerConfig::from_toml(text, p).unwrap_err();
        assert!(
            matches!(e, ConfigError::Misplaced { key, instead } if key == written && instead == place),
            "{text}: {e}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("`{written}`")) && msg.contains(&format!("`{place}`")),
            "{msg}"
        );
    }
    // Set in code instead of parsed: `check` refuses it too.
    let mut cfg = ServerConfig::default();
    cfg.fusion.accept_unknown_robots = true;
    let e = cfg.check().unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::Misplaced {
                instead: "ingest.accept_unknown_robots",
                ..
            }
        ),
        "{e}"
    );
    // The one place of each setting works.
    let cfg = ServerConfig::from_toml(
        "mission = \"m2\"\norigin = { lat_deg = 52.0, lon_deg = 4.37, alt_m = 0.0 }\n\
         [[robots]]\nid = \"ugv\"\nkind = \"ground\"\n[ingest]\naccept_unknown_robots = true",
        p,
    )
    .unwrap();
    let f = sarmap_server::fusion_config(&cfg);
    assert_eq!(f.mission, "m2");
    assert_eq!(f.origin.unwrap().lat_deg, 52.0);
    assert_eq!(f.robots.len(), 1);
    assert!(f.accept_unknown_robots);
}

#[test]
fn bad_fusion_values_are_refused_when_the_config_is_loaded() {
    // Before 2026-12-16 these loaded, and `sarmap serve` failed only once the demo had been
    // generated and the record opened.
    let p = Path::new("inline.toml");
    for (text, key, detail) in [
        ("[fusion]\nmin_score = 1.5", "fusion.min_score", "1.5"),
        ("[fusion]\npixel_sigma = -1.0", "fusion.pixel_sigma", "-1"),
        (
            "[fusion.tracker]\nsource_timeout_s = 0.0",
            "fusion.tracker",
            "source_timeout_s",
        ),
        (
            "[fusion.terrain_grid]\nrows = 0",
            "fusion.terrain_grid",
            "rows",
        ),
        (
            "[[fusion.classes]]\nname = \"cone\"\nsize_m = -0.5\nreference_height = \"feet\"",
            "fusion.classes[cone].size_m",
            "-0.5",
        ),
        (
            "origin = { lat_deg = 95.0, lon_deg = 4.37, alt_m = 0.0 }",
            "origin",
            "95",
        ),
    ] {
        let e = ServerConfig::from_toml(text, p).unwrap_err();
        match &e {
            ConfigError::Fusion { key: k, detail: d } => {
                assert_eq!(k, key, "{text}: {e}");
                assert!(d.contains(detail), "{text}: {e}");
            }
            other => panic!("{text}: expected a fusion value error, got {other}"),
        }
    }
    let e = ServerConfig::from_toml("[demo]\nenabled = true\nscenario = \"moon\"", p).unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::Invalid {
                key: "demo.scenario",
                ..
            }
        ),
        "{e}"
    );
}

#[tokio::test]
async fn a_bad_fusion_value_stops_the_server_before_anything_starts() {
    // The demo on and a value the pipeline refuses: the start fails on the config, before the
    // demo is generated or the record is opened (it used to fail after both).
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("never.db");
    let mut cfg = ServerConfig::embedded_demo();
    cfg.store.path = db.clone();
    cfg.http.bind = "127.0.0.1:0".into();
    cfg.fusion.min_score = 2.0;
    let e = sarmap_server::Server::start(cfg).await.err().unwrap();
    assert!(
        matches!(
            e,
            sarmap_server::ServerError::Config(ConfigError::Fusion { ref key, .. })
                if key == "fusion.min_score"
        ),
        "{e}"
    );
    assert!(
        !db.exists(),
        "the record was opened before the config was checked"
    );
}

#[test]
fn embedded_demo_is_valid() {
    let c = ServerConfig::embedded_demo();
    c.check().unwrap();
    assert!(c.demo.enabled);
    assert_eq!(c.robots.len(), 2);
    // Its placeholder origin lets every export work (docs/assumptions.md); a config file has
    // none unless it sets one.
    assert_eq!(c.origin, Some(sarmap_server::DEMO_ORIGIN));
    assert_eq!(ServerConfig::default().origin, None);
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

#[test]
fn auth_keys_are_checked_on_load() {
    let p = Path::new("inline.toml");
    let invalid = |text: &str| match ServerConfig::from_toml(text, p) {
        Err(ConfigError::Invalid { key, .. }) => key,
        other => panic!("{text}: {other:?}"),
    };
    let e = ServerConfig::from_toml("[auth]\nanonymous = true", p).unwrap_err();
    assert!(matches!(e, ConfigError::Parse { .. }), "unknown key: {e}");
    let e = ServerConfig::from_toml(
        "[[auth.tokens]]\nname = \"a\"\nrole = \"admin\"\nsha256 = \"\"",
        p,
    )
    .unwrap_err();
    assert!(matches!(e, ConfigError::Parse { .. }), "unknown role: {e}");
    let digest = "0".repeat(64);
    let token = |name: &str, sha: &str| {
        format!("[[auth.tokens]]\nname = \"{name}\"\nrole = \"viewer\"\nsha256 = \"{sha}\"\n")
    };
    assert_eq!(invalid(&token("a", "00")), "auth.tokens.sha256");
    assert_eq!(
        invalid(&token("a", &digest.to_uppercase().replace('0', "A"))),
        "auth.tokens.sha256"
    );
    assert_eq!(invalid(&token("a b", &digest)), "auth.tokens.name");
    let dup = token("a", &digest) + &token("a", &"1".repeat(64));
    let e = ServerConfig::from_toml(&dup, p).unwrap_err();
    assert!(e.to_string().contains("duplicate token name"), "{e}");
    let dup = token("a", &digest) + &token("b", &digest);
    let e = ServerConfig::from_toml(&dup, p).unwrap_err();
    assert!(e.to_string().contains("duplicate token digest"), "{e}");
    assert_eq!(
        invalid("[auth]\nwrites_per_minute = 0"),
        "auth.writes_per_minute"
    );
    assert_eq!(
        invalid("[http]\nallowed_origins = [\"https://a.example/path\"]"),
        "http.allowed_origins"
    );
    assert_eq!(
        invalid("[http]\nmax_body_bytes = 10"),
        "http.max_body_bytes"
    );
    let cfg = ServerConfig::from_toml(
        &(String::from("[http]\nallowed_origins = [\"https://sar.example.org\"]\n")
            + &token("medic-1", &digest)),
        p,
    )
    .unwrap();
    assert_eq!(cfg.auth.tokens[0].name, "medic-1");
}

#[test]
fn zenoh_access_settings_are_checked_on_load() {
    let p = Path::new("inline.toml");
    let e = ServerConfig::from_toml("[zenoh]\nlisten = [\"tls/0.0.0.0:7447\"]", p).unwrap_err();
    assert!(matches!(e, ConfigError::Zenoh(_)), "{e}");
    assert!(e.to_string().contains("zenoh.tls.certificate"), "{e}");
    let e = ServerConfig::from_toml(
        "[zenoh.tls]\nroot_ca_certificate = \"/nonexistent/ca.pem\"",
        p,
    )
    .unwrap_err();
    assert!(e.to_string().contains("/nonexistent/ca.pem"), "{e}");
    let e = ServerConfig::from_toml("[zenoh.tls]\nenable_mtsl = true", p).unwrap_err();
    assert!(matches!(e, ConfigError::Parse { .. }), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let users = dir.path().join("users");
    write_secret(&users, "ugv:pw\n");
    let text = format!(
        "[ingest]\naccept_unknown_robots = true\n[zenoh.auth]\ndictionary_file = {:?}\n\
         [zenoh.access_control]\nenabled = true",
        users.display().to_string()
    );
    let e = ServerConfig::from_toml(&text, p).unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::Invalid {
                key: "ingest.accept_unknown_robots",
                ..
            }
        ),
        "{e}"
    );
}

/// deploy/zenoh's examples load and pass the check once their certificates exist (made here by
/// deploy/make-test-certs.sh; the examples' paths are pointed at them).
#[test]
fn the_deploy_zenoh_examples_are_valid_configs() {
    let dir = tempfile::tempdir().unwrap();
    let pki = dir.path().join("pki");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = std::process::Command::new("bash")
        .arg(root.join("deploy/make-test-certs.sh"))
        .arg(&pki)
        .args(["ugv", "drone"])
        .output()
        .expect("running deploy/make-test-certs.sh (needs bash and openssl)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let pki_s = format!("{}/", pki.display());
    let server = std::fs::read_to_string(root.join("deploy/zenoh/server.toml")).unwrap();
    let cfg = ServerConfig::from_toml(
        &server.replace("deploy/pki/", &pki_s),
        Path::new("server.toml"),
    )
    .unwrap();
    assert!(cfg.zenoh.access_control.enabled && cfg.zenoh.tls.enable_mtls);
    let robot = std::fs::read_to_string(root.join("deploy/zenoh/robot-ugv.toml")).unwrap();
    let table: toml::Table = toml::from_str(&robot.replace("/etc/sarmap/pki/", &pki_s)).unwrap();
    let bus: sarmap_bus::BusConfig = table["zenoh"].clone().try_into().unwrap();
    bus.check().unwrap();
    assert_eq!(bus.tls.certificate, Some(pki.join("ugv.pem")));
    let usrpwd = std::fs::read_to_string(root.join("deploy/zenoh/robot-ugv-usrpwd.toml")).unwrap();
    let pw = dir.path().join("zenoh-ugv.password");
    write_secret(&pw, "pw\n");
    let text = usrpwd
        .replace("/etc/sarmap/pki/", &pki_s)
        .replace("/etc/sarmap/zenoh-ugv.password", &pw.display().to_string());
    let table: toml::Table = toml::from_str(&text).unwrap();
    let bus: sarmap_bus::BusConfig = table["zenoh"].clone().try_into().unwrap();
    bus.check().unwrap();
    assert_eq!(bus.auth.user.as_deref(), Some("ugv"));
}

/// Writes a secret file as an operator must (mode 0600: the check refuses looser ones).
fn write_secret(path: &Path, text: &str) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::write(path, text).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).unwrap();
}

/// deploy/mesh's station examples load and pass the check, with distinct ids and numbers and the
/// same mission and origin; a `[station]` table with a bad value is refused naming its key.
#[test]
fn the_deploy_mesh_stations_are_valid_configs_and_station_values_are_checked() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let load = |name: &str| {
        let p = root.join("deploy/mesh").join(name);
        ServerConfig::from_toml(&std::fs::read_to_string(&p).unwrap(), &p).unwrap()
    };
    let (n, s) = (load("station-north.toml"), load("station-south.toml"));
    let (sn, ss) = (n.station.clone().unwrap(), s.station.clone().unwrap());
    assert_ne!(sn.id, ss.id);
    assert_ne!(sn.number, ss.number);
    assert_eq!(
        (n.mission.as_str(), n.origin),
        (s.mission.as_str(), s.origin)
    );
    assert_eq!(n.zenoh.mode, "client");
    let robots = |c: &ServerConfig| c.robots.iter().map(|r| r.id.clone()).collect::<Vec<_>>();
    assert!(
        robots(&n).iter().all(|r| !robots(&s).contains(r)),
        "each robot at one station"
    );

    let base = "mission = \"m\"\n[station]\n";
    for (table, key) in [
        ("id = \"a/b\"\nnumber = 1\n", "station.id"),
        ("id = \"a\"\nnumber = 0\n", "station.number"),
        ("id = \"a\"\nnumber = 1000000\n", "station.number"),
        (
            "id = \"a\"\nnumber = 1\nheartbeat_ms = 0\n",
            "station.heartbeat_ms",
        ),
        (
            "id = \"a\"\nnumber = 1\n[station.association]\ngate_m = 9.0\nmax_gate_m = 2.0\n",
            "station.association",
        ),
    ] {
        let e = ServerConfig::from_toml(&format!("{base}{table}"), Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains(key), "{table}: {e}");
    }
    let acl = "mission = \"m\"\n[zenoh.access_control]\nenabled = true\n[station]\nid = \"a\"\nnumber = 1\n";
    let e = ServerConfig::from_toml(acl, Path::new("x.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("zenoh.access_control.enabled"), "{e}");
}
