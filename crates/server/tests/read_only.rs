//! The mission record is on a read-only file system when the server starts (a damaged disk
//! remounted read-only, a debrief copy on write-protected media): the server still serves the
//! recorded map, says on `/healthz` why it is read-only, refuses crew actions and robot frames
//! with a reason and a count, and leaves the file byte for byte as it was.
//!
//! Read-only for real: as root (CI) the folder is bind-mounted read-only in a mount namespace of
//! this test's own (`unshare`; a file mode does not stop root), otherwise its modes are cleared.
//! Its own test binary: the namespace belongs to the thread that makes it and every thread that
//! thread starts afterwards, here the second server's runtime.
// unshare, mount and geteuid are libc calls with no Rust wrapper in the workspace.
#![allow(clippy::unwrap_used, unsafe_code)]

mod common;
use common::*;
use sarmap_bus::Publisher;
use sarmap_protocol::{Encoding, Message};
use sarmap_server::{ServerConfig, pipeline, replay_record};
use sarmap_store::Store;
use std::ffi::CString;
use std::path::Path;
use std::time::Duration;

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// Makes `dir` read-only for this thread and the threads it starts from now on.
fn make_read_only(dir: &Path) {
    // SAFETY: plain syscall.
    if unsafe { libc::geteuid() } != 0 {
        use std::os::unix::fs::PermissionsExt;
        for f in std::fs::read_dir(dir).unwrap() {
            let f = f.unwrap().path();
            std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o444)).unwrap();
        }
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o555)).unwrap();
        return;
    }
    let c = |p: &str| CString::new(p).unwrap();
    let d = c(dir.to_str().unwrap());
    // SAFETY: syscalls with NUL-terminated paths that outlive the calls. MS_PRIVATE first, so
    // the read-only mount stays inside this namespace instead of propagating to the machine's.
    unsafe {
        assert_eq!(
            libc::unshare(libc::CLONE_NEWNS),
            0,
            "unshare(CLONE_NEWNS) as root: {}",
            std::io::Error::last_os_error()
        );
        let root = c("/");
        let none = c("none");
        assert_eq!(
            libc::mount(
                none.as_ptr(),
                root.as_ptr(),
                std::ptr::null(),
                libc::MS_REC | libc::MS_PRIVATE,
                std::ptr::null()
            ),
            0,
            "make / private: {}",
            std::io::Error::last_os_error()
        );
        assert_eq!(
            libc::mount(
                d.as_ptr(),
                d.as_ptr(),
                std::ptr::null(),
                libc::MS_BIND,
                std::ptr::null()
            ),
            0,
            "bind {dir:?}: {}",
            std::io::Error::last_os_error()
        );
        assert_eq!(
            libc::mount(
                none.as_ptr(),
                d.as_ptr(),
                std::ptr::null(),
                libc::MS_REMOUNT | libc::MS_BIND | libc::MS_RDONLY,
                std::ptr::null()
            ),
            0,
            "remount {dir:?} read-only: {}",
            std::io::Error::last_os_error()
        );
    }
}

/// Every file in `dir` with its length and a hash of its bytes.
fn files(dir: &Path) -> Vec<(String, u64, u64)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|f| {
            let p = f.unwrap().path();
            let bytes = std::fs::read(&p).unwrap();
            let mut h = std::hash::DefaultHasher::new();
            std::hash::Hash::hash(&bytes, &mut h);
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                bytes.len() as u64,
                std::hash::Hasher::finish(&h),
            )
        })
        .collect();
    v.sort();
    v
}

fn full_replay(cfg: &ServerConfig) -> serde_json::Value {
    let store = Store::open_read_only(&cfg.store.path).unwrap();
    let mut f = pipeline(cfg).unwrap();
    replay_record(&store, &mut f, None, |_, _| {}).unwrap();
    serde_json::to_value(f.victims()).unwrap()
}

#[test]
fn a_read_only_record_is_served_read_only_and_left_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("m.db");
    let mut cfg = config("ro", free_port(), &db);
    cfg.robots = fixed_robots(&["cam"]);
    cfg.store.snapshot_every_entries = 10;
    let cam = fixed_camera("cam", 0.0);

    // The mission, recorded by a server on a writable disk.
    runtime().block_on(async {
        let port = free_port();
        cfg.zenoh = sarmap_bus::BusConfig::loopback(port, &[]);
        let server = start(cfg.clone()).await;
        let session = publisher_session(port, "ro").await;
        let p = Publisher::new(session.clone(), "ro", Encoding::Cbor);
        p.publish(&Message::Camera(cam.clone())).await.unwrap();
        let mut tick = tokio::time::interval(Duration::from_millis(10));
        for n in 1..=30 {
            tick.tick().await;
            p.publish(&people_frame("cam", &cam, n, sarmap_bus::now_ns()))
                .await
                .unwrap();
        }
        let t0 = tokio::time::Instant::now();
        loop {
            let r = get_json(server.http_addr, "/api/v1/robots").await;
            let v = get_json(server.http_addr, "/api/v1/victims").await;
            if count(robot_entry(&r, "cam"), "accepted") == 31
                && !v["victims"].as_array().unwrap().is_empty()
            {
                break;
            }
            assert!(t0.elapsed() < WAIT, "mission not recorded: {r} {v}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        server.shutdown().await;
    });
    // The last connections (snapshot writer, checkpointer) close on their own threads just
    // after shutdown returns; SQLite removes a WAL and its index at the last close.
    let t0 = std::time::Instant::now();
    let names = || -> Vec<String> {
        std::fs::read_dir(dir.path())
            .unwrap()
            .map(|f| f.unwrap().file_name().to_string_lossy().into_owned())
            .collect()
    };
    while names()
        .iter()
        .any(|n| n.ends_with("-wal") || n.ends_with("-shm"))
    {
        assert!(
            t0.elapsed() < WAIT,
            "the record was never closed: {:?}",
            names()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let before = files(dir.path());
    println!("before: {before:?}");
    assert!(before.iter().any(|(n, _, _)| n == "m.db"), "{before:?}");

    make_read_only(dir.path());
    assert!(
        Store::is_unwritable(&db),
        "the record must really be unwritable"
    );
    assert!(Store::open(&db, cfg.store.durability).is_err());
    let want = full_replay(&cfg);

    runtime().block_on(async {
        let port = free_port();
        cfg.zenoh = sarmap_bus::BusConfig::loopback(port, &[]);
        let server = start(cfg.clone()).await;
        let addr = server.http_addr;
        let (status, body) = http(addr, "GET", "/healthz", None).await;
        assert_eq!(status, 503, "{body}");
        let h: serde_json::Value = serde_json::from_str(&body).unwrap();
        assert_eq!(h["status"], "read_only", "{body}");
        assert!(
            h["record_error"].as_str().unwrap_or("").contains("m.db"),
            "the reason names the file: {body}"
        );
        // The recorded map, whole.
        let v = get_json(addr, "/api/v1/victims").await;
        assert!(!want.as_array().unwrap().is_empty());
        assert_eq!(v["victims"], want);
        let id = v["victims"][0]["id"].as_u64().unwrap();
        // The debrief reads it too: the timeline at the record's end is the same map.
        let span = get_json(addr, "/api/v1/timeline").await;
        let end = span["end_ns"].as_i64().unwrap();
        let at = get_json(addr, &format!("/api/v1/timeline?at={end}")).await;
        assert_eq!(at["victims"]["victims"], want, "{at}");

        // A crew action is refused with why, and changes nothing.
        let (status, body) = http(
            addr,
            "POST",
            &format!("/api/v1/victims/{id}/actions"),
            Some(r#"{"action":"confirm","author":"medic1"}"#),
        )
        .await;
        assert_eq!(status, 503, "{body}");
        assert!(body.contains("read-only"), "{body}");

        // Robot frames are refused and counted under their robot, not taken into the map.
        let session = publisher_session(port, "ro").await;
        let p = Publisher::new(session.clone(), "ro", Encoding::Cbor);
        for n in 31..=40 {
            p.publish(&people_frame("cam", &cam, n, sarmap_bus::now_ns()))
                .await
                .unwrap();
        }
        let t0 = tokio::time::Instant::now();
        loop {
            let r = get_json(addr, "/api/v1/robots").await;
            let failed = reasons(robot_entry(&r, "cam"), "rejected_by_reason")
                .get("record_failed")
                .copied()
                .unwrap_or(0);
            if failed >= 10 {
                break;
            }
            assert!(t0.elapsed() < WAIT, "frames not refused: {r}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let (_, m) = http(addr, "GET", "/metrics", None).await;
        assert!(metric(&m, "sarmap_store_errors_total ") >= 1.0, "{m}");
        let v = get_json(addr, "/api/v1/victims").await;
        assert_eq!(v["victims"], want, "nothing unrecorded reached the map");
        server.shutdown().await;
    });
    assert_eq!(files(dir.path()), before, "the files are untouched");
}
