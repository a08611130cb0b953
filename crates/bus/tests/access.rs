//! Robot access on Zenoh, with real sessions on loopback and certificates made at test time by
//! deploy/make-test-certs.sh: mTLS keeps peers without a certificate of the mission's CA out,
//! the generated access control lets a robot publish only under its own key space and nobody
//! but the server under `@server`, and the transport drops messages above `max_message_bytes`.
#![allow(clippy::unwrap_used)]

use sarmap_bus::zenoh::qos::CongestionControl;
use sarmap_bus::{
    AccessControlConfig, AccessPolicy, AuthConfig, BusConfig, Publisher, RawSample, Subscription,
    TlsConfig, open, open_with_access, subscribe,
};
use sarmap_protocol::*;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Generous bound for events that must happen (a loaded CI machine is slow); never a speed claim.
const WAIT: Duration = Duration::from_secs(60);
const MISSION: &str = "m1";

/// A fresh CA with certificates for `server` and `ids`, made by the deploy script.
fn make_certs(ids: &[&str]) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let pki = tmp.path().join("pki");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/make-test-certs.sh");
    let out = std::process::Command::new("bash")
        .arg(&script)
        .arg(&pki)
        .args(ids)
        .output()
        .expect("running deploy/make-test-certs.sh (needs bash and openssl)");
    assert!(
        out.status.success(),
        "make-test-certs.sh failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    (tmp, pki)
}

fn tls(pki: &Path, id: &str, mtls: bool) -> TlsConfig {
    TlsConfig {
        root_ca_certificate: Some(pki.join("ca.pem")),
        certificate: mtls.then(|| pki.join(format!("{id}.pem"))),
        private_key: mtls.then(|| pki.join(format!("{id}.key"))),
        enable_mtls: mtls,
        verify_name_on_connect: true,
    }
}

/// The base station: mTLS listener (plus a plain TCP one when `tcp_port` is given, a tool port
/// where only the access control stands between a peer and the mission).
fn server_cfg(pki: &Path, port: u16, tcp_port: Option<u16>, readers: &[&str]) -> BusConfig {
    let mut listen = vec![format!("tls/127.0.0.1:{port}")];
    listen.extend(tcp_port.map(|p| format!("tcp/127.0.0.1:{p}")));
    BusConfig {
        listen,
        tls: tls(pki, "server", true),
        access_control: AccessControlConfig {
            enabled: true,
            readers: readers.iter().map(|r| r.to_string()).collect(),
            file: None,
        },
        ..BusConfig::default()
    }
}

/// A robot (or any node) that only connects out, over TLS.
fn node_cfg(tls: TlsConfig, server_port: u16) -> BusConfig {
    BusConfig {
        listen: vec![],
        connect: vec![format!("tls/127.0.0.1:{server_port}")],
        tls,
        ..BusConfig::default()
    }
}

fn policy(robots: &[&str]) -> AccessPolicy {
    AccessPolicy {
        mission: MISSION.into(),
        robots: robots.iter().map(|r| r.to_string()).collect(),
    }
}

/// Writes a secret file the way an operator must (mode 0600: the check refuses looser ones).
fn write_secret(path: &Path, text: &str) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::write(path, text).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).unwrap();
}

fn port() -> u16 {
    sarmap_bus::free_loopback_port().unwrap()
}

fn pose(robot: &str, x: f64) -> Message {
    Message::Pose(RobotPose {
        v: 1,
        robot: robot.into(),
        stamp_ns: 1_000,
        position_enu: Some([x, x, 0.0]),
        geodetic: None,
        height_agl_m: None,
        orientation: [0.0, 0.0, 0.0, 1.0],
        covariance: None,
        source: PoseSource::Static,
        fix: None,
        quality: None,
    })
}

fn victims_key() -> String {
    server_key(MISSION, ServerTopic::Victims)
}

fn server_out() -> String {
    format!("sarmap/@v1/{MISSION}/@server/**")
}

async fn recv(sub: &mut Subscription, what: &str) -> RawSample {
    tokio::time::timeout(WAIT, sub.rx.recv())
        .await
        .unwrap_or_else(|_| panic!("{what}: nothing arrived in {WAIT:?}"))
        .unwrap()
}

/// Until `node` knows a subscriber of `key` (the link is up and declarations crossed it).
async fn wait_known(node: &zenoh::Session, key: &str) {
    let known = sarmap_bus::wait_for_subscriber(node, key, WAIT)
        .await
        .unwrap();
    assert!(
        known,
        "no subscriber for {key} reached the node in {WAIT:?}"
    );
}

fn x_of(s: &RawSample) -> f64 {
    match decode_message(&s.key, &s.payload, s.encoding).unwrap().1 {
        Message::Pose(p) => p.position_enu.unwrap()[0],
        other => panic!("expected a pose, got {other:?}"),
    }
}

/// Puts with `Block` on every key, so the forged and the control message share one queue and
/// one link and arrive (or not) in the order sent.
async fn put(p: &Publisher, key: &str, payload: Vec<u8>) {
    p.put_raw(key, payload, Encoding::Json, CongestionControl::Block)
        .await
        .unwrap();
}

/// Puts `payload` on `key` every 100 ms until `sub` receives it: a subscription declared on a
/// remote node reaches the publisher some time after it is made, and `wait_for_subscriber`
/// also counts the publisher's own local subscribers.
async fn put_until(p: &Publisher, key: &str, payload: &[u8], sub: &mut Subscription, what: &str) {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        put(p, key, payload.to_vec()).await;
        if let Ok(Some(s)) = tokio::time::timeout(Duration::from_millis(100), sub.rx.recv()).await
            && s.payload == payload
        {
            return;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "{what}: nothing arrived in {WAIT:?}"
        );
    }
}

fn json_of(msg: &Message) -> Vec<u8> {
    encode_message(msg, Encoding::Json).unwrap()
}

fn forged_victims() -> Vec<u8> {
    br#"{"v":1,"victims":[{"id":1,"position_enu":[500.0,500.0,0.0]}]}"#.to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_gets_through_but_cannot_publish_as_another_robot_or_as_the_server() {
    let (_tmp, pki) = make_certs(&["ugv", "uav"]);
    let sp = port();
    let server = open_with_access(
        &server_cfg(&pki, sp, None, &[]),
        Some(&policy(&["ugv", "uav"])),
    )
    .await
    .unwrap();
    let mut robots = subscribe(&server, &mission_selector(MISSION), 64)
        .await
        .unwrap();
    let mut out = subscribe(&server, &server_out(), 64).await.unwrap();

    let ugv = open(&node_cfg(tls(&pki, "ugv", true), sp)).await.unwrap();
    wait_known(&ugv, &format!("sarmap/@v1/{MISSION}/ugv/pose")).await;
    let p = Publisher::new(ugv.clone(), MISSION, Encoding::Json);
    // Forged first, the robot's own pose last: one session, one link, one queue, so anything
    // the server let through would be in its queues before the control.
    put(
        &p,
        &format!("sarmap/@v1/{MISSION}/uav/pose"),
        json_of(&pose("uav", 500.0)),
    )
    .await;
    put(&p, &victims_key(), forged_victims()).await;
    put(
        &p,
        &format!("sarmap/@v1/{MISSION}/ugv/pose"),
        json_of(&pose("ugv", 1.0)),
    )
    .await;

    let s = recv(&mut robots, "the robot's own pose").await;
    assert_eq!(
        s.key,
        format!("sarmap/@v1/{MISSION}/ugv/pose"),
        "ugv published as uav"
    );
    assert_eq!(x_of(&s), 1.0);
    assert!(
        robots.rx.try_recv().is_err(),
        "a second robot message arrived"
    );
    assert!(
        out.rx.try_recv().is_err(),
        "a robot published under @server and the server's own subscriber took it"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_without_credentials_can_neither_publish_as_a_robot_nor_read_the_mission() {
    let (_tmp, pki) = make_certs(&["ugv", "viewer"]);
    // A second CA's "ugv": the right name, signed by nobody the server trusts.
    let (_tmp2, foreign) = make_certs(&["ugv"]);
    let (sp, tcp) = (port(), port());
    let server = open_with_access(
        &server_cfg(&pki, sp, Some(tcp), &["viewer"]),
        Some(&policy(&["ugv"])),
    )
    .await
    .unwrap();
    let mut robots = subscribe(&server, &mission_selector(MISSION), 64)
        .await
        .unwrap();
    let mut out = subscribe(&server, &server_out(), 64).await.unwrap();

    // Three intruders: TLS without a client certificate, TLS with a certificate of another CA,
    // plain TCP on the tool port (connected: only the access control stops it).
    let no_cert = open(&node_cfg(tls(&pki, "ugv", false), sp)).await.unwrap();
    let mut foreign_tls = tls(&foreign, "ugv", true);
    foreign_tls.root_ca_certificate = Some(pki.join("ca.pem"));
    let wrong_ca = open(&node_cfg(foreign_tls, sp)).await.unwrap();
    let plain = open(&BusConfig {
        listen: vec![],
        connect: vec![format!("tcp/127.0.0.1:{tcp}")],
        ..BusConfig::default()
    })
    .await
    .unwrap();
    let intruders = [
        ("no certificate", &no_cert),
        ("foreign CA", &wrong_ca),
        ("plain TCP", &plain),
    ];
    let mut taps = vec![];
    for (name, s) in intruders {
        let mission = subscribe(s, &mission_selector(MISSION), 64).await.unwrap();
        let map = subscribe(s, &victims_key(), 64).await.unwrap();
        taps.push((name, mission, map));
        let p = Publisher::new(s.clone(), MISSION, Encoding::Json);
        put(
            &p,
            &format!("sarmap/@v1/{MISSION}/ugv/pose"),
            json_of(&pose("ugv", 500.0)),
        )
        .await;
        put(&p, &victims_key(), forged_victims()).await;
    }

    // The legitimate robot and reader get through (the controls).
    let ugv = open(&node_cfg(tls(&pki, "ugv", true), sp)).await.unwrap();
    wait_known(&ugv, &format!("sarmap/@v1/{MISSION}/ugv/pose")).await;
    // A reader connects in client mode: a Zenoh peer forwards robot streams to its clients,
    // not to other peers (a peer-mode reader would get only the @server output).
    let viewer = open(&BusConfig {
        mode: "client".into(),
        ..node_cfg(tls(&pki, "viewer", true), sp)
    })
    .await
    .unwrap();
    let mut view = subscribe(&viewer, &victims_key(), 64).await.unwrap();
    let mut view_robots = subscribe(&viewer, &mission_selector(MISSION), 64)
        .await
        .unwrap();
    let p = Publisher::new(ugv.clone(), MISSION, Encoding::Json);
    put(
        &p,
        &format!("sarmap/@v1/{MISSION}/ugv/pose"),
        json_of(&pose("ugv", 1.0)),
    )
    .await;
    let s = recv(&mut robots, "the robot's pose").await;
    assert_eq!(x_of(&s), 1.0, "an intruder's pose reached the server");
    let server_pub = Publisher::new(server.clone(), MISSION, Encoding::Json);
    let map = br#"{"v":1,"victims":[]}"#;
    put_until(
        &server_pub,
        &victims_key(),
        map,
        &mut view,
        "the server's map at the reader",
    )
    .await;

    // The plain-TCP intruder is connected, yet the server's subscription never reached it: it
    // has nowhere to send a put, and its own subscriptions were refused on arrival.
    let server_zid = server.info().zid().await;
    let deadline = tokio::time::Instant::now() + WAIT;
    while !plain.info().peers_zid().await.any(|z| z == server_zid) {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the TCP intruder never connected"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    for (name, s) in [("no certificate", &no_cert), ("foreign CA", &wrong_ca)] {
        let peers: Vec<_> = s.info().peers_zid().await.collect();
        assert!(
            peers.is_empty(),
            "{name}: the TLS handshake should have refused it"
        );
    }
    // A key none of the intruder's own subscriptions match, only the server's @server/**.
    let known = sarmap_bus::wait_for_subscriber(
        &plain,
        &server_key(MISSION, ServerTopic::Robots),
        Duration::from_millis(500),
    )
    .await
    .unwrap();
    assert!(
        !known,
        "the server's subscription was declared to an unauthenticated peer"
    );
    // The server's second put follows the first on every link; the reader has both before we
    // look at the intruders' queues.
    let map2 = br#"{"v":1,"victims":[],"n":2}"#;
    put(&server_pub, &victims_key(), map2.to_vec()).await;
    while recv(&mut view, "the server's second map at the reader")
        .await
        .payload
        != map2
    {}
    put(
        &p,
        &format!("sarmap/@v1/{MISSION}/ugv/pose"),
        json_of(&pose("ugv", 2.0)),
    )
    .await;
    assert_eq!(
        x_of(&recv(&mut robots, "the robot's second pose").await),
        2.0
    );
    loop {
        let s = recv(&mut view_robots, "the robot's second pose at the reader").await;
        if x_of(&s) == 2.0 {
            break;
        }
        assert_eq!(x_of(&s), 1.0, "the reader got an intruder's pose");
    }
    // A tap holds its own node's forgeries (local delivery) and nothing else.
    for (name, mission, map) in &mut taps {
        while let Ok(s) = mission.rx.try_recv() {
            assert_eq!(x_of(&s), 500.0, "{name} read a robot stream");
        }
        while let Ok(s) = map.rx.try_recv() {
            assert_eq!(s.payload, forged_victims(), "{name} read the server's map");
        }
    }
    assert!(
        robots.rx.try_recv().is_err(),
        "an intruder's message reached the server"
    );
    // The server's @server subscriber sees the server's own (local) puts, never a forged map.
    while let Ok(s) = out.rx.try_recv() {
        assert_ne!(
            s.payload,
            forged_victims(),
            "a forged map reached the server"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_access_control_the_same_forgeries_get_through() {
    // The control for the tests above: with plain TCP and no rules, the harness sees a forged
    // robot pose, a forged map and an eavesdropper, so it can tell when protection fails.
    let sp = port();
    let server = open(&BusConfig::loopback(sp, &[])).await.unwrap();
    let mut robots = subscribe(&server, &mission_selector(MISSION), 64)
        .await
        .unwrap();
    let mut out = subscribe(&server, &server_out(), 64).await.unwrap();
    let rogue = open(&BusConfig {
        listen: vec![],
        connect: vec![format!("tcp/127.0.0.1:{sp}")],
        ..BusConfig::default()
    })
    .await
    .unwrap();
    // Both server subscriptions are remote to the rogue, so knowing them means they arrived.
    wait_known(&rogue, &format!("sarmap/@v1/{MISSION}/ugv/pose")).await;
    wait_known(&rogue, &victims_key()).await;
    let p = Publisher::new(rogue.clone(), MISSION, Encoding::Json);
    put(
        &p,
        &format!("sarmap/@v1/{MISSION}/ugv/pose"),
        json_of(&pose("ugv", 500.0)),
    )
    .await;
    put(&p, &victims_key(), forged_victims()).await;
    assert_eq!(x_of(&recv(&mut robots, "the forged pose").await), 500.0);
    assert_eq!(
        recv(&mut out, "the forged map").await.payload,
        forged_victims()
    );
    let mut tap = subscribe(&rogue, &victims_key(), 64).await.unwrap();
    let server_pub = Publisher::new(server.clone(), MISSION, Encoding::Json);
    put_until(
        &server_pub,
        &victims_key(),
        b"{}",
        &mut tap,
        "the map at the eavesdropper",
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn user_password_identifies_a_robot_and_a_peer_without_it_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dict = tmp.path().join("zenoh-users.txt");
    write_secret(&dict, "ugv:correct-horse\n");
    let pw = tmp.path().join("ugv.password");
    write_secret(&pw, "correct-horse\n");
    let bad = tmp.path().join("bad.password");
    write_secret(&bad, "guess\n");
    let sp = port();
    let server = open_with_access(
        &BusConfig {
            auth: AuthConfig {
                dictionary_file: Some(dict),
                ..AuthConfig::default()
            },
            access_control: AccessControlConfig {
                enabled: true,
                ..AccessControlConfig::default()
            },
            ..BusConfig::loopback(sp, &[])
        },
        Some(&policy(&["ugv", "uav"])),
    )
    .await
    .unwrap();
    let mut robots = subscribe(&server, &mission_selector(MISSION), 64)
        .await
        .unwrap();
    let node = |user: &str, file: &Path| BusConfig {
        listen: vec![],
        connect: vec![format!("tcp/127.0.0.1:{sp}")],
        auth: AuthConfig {
            user: Some(user.into()),
            password_file: Some(file.to_path_buf()),
            dictionary_file: None,
        },
        ..BusConfig::default()
    };
    let guesser = open(&node("ugv", &bad)).await.unwrap();
    let nobody = open(&BusConfig {
        listen: vec![],
        connect: vec![format!("tcp/127.0.0.1:{sp}")],
        ..BusConfig::default()
    })
    .await
    .unwrap();
    let ugv = open(&node("ugv", &pw)).await.unwrap();
    wait_known(&ugv, &format!("sarmap/@v1/{MISSION}/ugv/pose")).await;
    let p = Publisher::new(ugv.clone(), MISSION, Encoding::Json);
    put(
        &p,
        &format!("sarmap/@v1/{MISSION}/uav/pose"),
        json_of(&pose("uav", 500.0)),
    )
    .await;
    put(
        &p,
        &format!("sarmap/@v1/{MISSION}/ugv/pose"),
        json_of(&pose("ugv", 1.0)),
    )
    .await;
    let s = recv(&mut robots, "the robot's pose").await;
    assert_eq!(
        s.key,
        format!("sarmap/@v1/{MISSION}/ugv/pose"),
        "ugv published as uav"
    );
    assert!(robots.rx.try_recv().is_err());
    for (name, s) in [("wrong password", &guesser), ("no credentials", &nobody)] {
        let peers: Vec<_> = s.info().peers_zid().await.collect();
        assert!(
            peers.is_empty(),
            "{name}: the handshake should have refused it"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_message_above_max_message_bytes_is_dropped_and_later_ones_arrive() {
    let sp = port();
    let limit = sarmap_bus::MIN_MESSAGE_BYTES;
    let server = open(&BusConfig {
        max_message_bytes: limit,
        ..BusConfig::loopback(sp, &[])
    })
    .await
    .unwrap();
    let mut robots = subscribe(&server, &mission_selector(MISSION), 64)
        .await
        .unwrap();
    let robot = open(&BusConfig::loopback(port(), &[sp])).await.unwrap();
    wait_known(&robot, &format!("sarmap/@v1/{MISSION}/ugv/pose")).await;
    let p = Publisher::new(robot.clone(), MISSION, Encoding::Json);
    let key = format!("sarmap/@v1/{MISSION}/ugv/pose");
    // 8 MiB: many fragments, far above the limit; then one just under the protocol's limit
    // (it must still arrive: the server counts it itself), then a normal pose.
    put(&p, &key, vec![b' '; 8 << 20]).await;
    put(&p, &key, vec![b' '; MAX_PAYLOAD_BYTES]).await;
    put(&p, &key, json_of(&pose("ugv", 3.0))).await;
    let first = recv(&mut robots, "the first message after the oversized one").await;
    assert_eq!(
        first.payload.len(),
        MAX_PAYLOAD_BYTES,
        "the 8 MiB message was delivered"
    );
    assert_eq!(x_of(&recv(&mut robots, "the pose").await), 3.0);
    assert_eq!(
        robots
            .stats
            .received
            .load(std::sync::atomic::Ordering::Relaxed),
        2
    );
}

#[test]
fn settings_are_checked_with_the_key_at_fault() {
    let err = |c: BusConfig| c.check().unwrap_err().to_string();
    let tls_listen = BusConfig {
        listen: vec!["tls/127.0.0.1:7447".into()],
        ..BusConfig::default()
    };
    assert!(err(tls_listen.clone()).contains("zenoh.tls.certificate"));
    let connect = BusConfig {
        connect: vec!["tls/127.0.0.1:7447".into()],
        ..BusConfig::default()
    };
    assert!(err(connect).contains("zenoh.tls.root_ca_certificate"));
    let missing = BusConfig {
        tls: TlsConfig {
            certificate: Some("/nonexistent/server.pem".into()),
            private_key: Some("/nonexistent/server.key".into()),
            ..TlsConfig::default()
        },
        ..tls_listen
    };
    let e = err(missing);
    assert!(
        e.contains("zenoh.tls.certificate") && e.contains("/nonexistent/server.pem"),
        "{e}"
    );
    let quic = BusConfig {
        listen: vec!["quic/127.0.0.1:7447".into()],
        ..BusConfig::default()
    };
    assert!(err(quic).contains("tcp/… and tls/… only"));
    let acl_without_identity = BusConfig {
        access_control: AccessControlConfig {
            enabled: true,
            ..AccessControlConfig::default()
        },
        ..BusConfig::default()
    };
    assert!(err(acl_without_identity).contains("enable_mtls"));
    let small = BusConfig {
        max_message_bytes: 1000,
        ..BusConfig::default()
    };
    assert!(err(small).contains("zenoh.max_message_bytes"));
    let tmp = tempfile::tempdir().unwrap();
    let pw = tmp.path().join("pw");
    write_secret(&pw, "s3cret-value\n");
    let bad_user = BusConfig {
        auth: AuthConfig {
            user: Some("not a robot id".into()),
            password_file: Some(pw),
            dictionary_file: None,
        },
        ..BusConfig::default()
    };
    let e = err(bad_user);
    assert!(
        e.contains("zenoh.auth.user") && !e.contains("s3cret"),
        "{e}"
    );
    let loose = tmp.path().join("loose");
    std::fs::write(&loose, "s3cret-value\n").unwrap();
    std::fs::set_permissions(&loose, std::os::unix::fs::PermissionsExt::from_mode(0o644)).unwrap();
    let e = err(BusConfig {
        auth: AuthConfig {
            user: Some("ugv".into()),
            password_file: Some(loose),
            dictionary_file: None,
        },
        ..BusConfig::default()
    });
    assert!(e.contains("chmod 600") && !e.contains("s3cret"), "{e}");
    BusConfig::default().check().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn access_control_needs_the_servers_robots() {
    let tmp = tempfile::tempdir().unwrap();
    let dict = tmp.path().join("users");
    write_secret(&dict, "ugv:pw\n");
    let cfg = BusConfig {
        auth: AuthConfig {
            dictionary_file: Some(dict),
            ..AuthConfig::default()
        },
        access_control: AccessControlConfig {
            enabled: true,
            ..AccessControlConfig::default()
        },
        ..BusConfig::loopback(port(), &[])
    };
    let e = open(&cfg).await.err().unwrap().to_string();
    assert!(e.contains("zenoh.access_control.enabled"), "{e}");
}
