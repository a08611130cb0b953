//! Measures what an oversized Zenoh message costs the receiver (docs/server.md, "Robot access
//! on Zenoh"): run the receiver, then the sender, in two processes so their memory is apart.
//!
//! ```text
//! cargo run -p sarmap-bus --example oversize -- recv 7450 1048576   # port, max_message_bytes
//! cargo run -p sarmap-bus --example oversize -- send 7450 123       # port, payload MiB
//! ```
//!
//! The receiver prints its peak resident memory (VmHWM, Linux) before and after, and what it
//! received: the big payload (if delivered) and the small message the sender puts after it.
#![allow(clippy::unwrap_used)]

use sarmap_bus::zenoh::qos::CongestionControl;
use sarmap_bus::{BusConfig, Publisher, open, subscribe};
use sarmap_protocol::Encoding;
use std::time::Duration;

fn vm_hwm_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (role, port) = (args[1].as_str(), args[2].parse::<u16>().unwrap());
    let key = "sarmap/@v1/m1/ugv/pose";
    match role {
        "recv" => {
            let limit: usize = args[3].parse().unwrap();
            let s = open(&BusConfig {
                max_message_bytes: limit,
                ..BusConfig::loopback(port, &[])
            })
            .await
            .unwrap();
            let mut sub = subscribe(&s, key, 16).await.unwrap();
            println!(
                "receiver ready, max_message_bytes {limit}, VmHWM {} KiB",
                vm_hwm_kib()
            );
            loop {
                let Ok(Some(m)) =
                    tokio::time::timeout(Duration::from_secs(120), sub.rx.recv()).await
                else {
                    println!("nothing more in 120 s");
                    break;
                };
                println!(
                    "received {} bytes, VmHWM {} KiB",
                    m.payload.len(),
                    vm_hwm_kib()
                );
                if m.payload.len() < 1024 {
                    break;
                }
            }
        }
        "send" => {
            let mib: usize = args[3].parse().unwrap();
            let s = open(&BusConfig::loopback(
                sarmap_bus::free_loopback_port().unwrap(),
                &[port],
            ))
            .await
            .unwrap();
            assert!(
                sarmap_bus::wait_for_subscriber(&s, key, Duration::from_secs(30))
                    .await
                    .unwrap()
            );
            let p = Publisher::new(s.clone(), "m1", Encoding::Json);
            let t0 = std::time::Instant::now();
            p.put_raw(
                key,
                vec![b' '; mib << 20],
                Encoding::Json,
                CongestionControl::Block,
            )
            .await
            .unwrap();
            p.put_raw(
                key,
                b"{}".to_vec(),
                Encoding::Json,
                CongestionControl::Block,
            )
            .await
            .unwrap();
            println!("sent {mib} MiB and a small message in {:?}", t0.elapsed());
            // Let the transport flush before the session closes.
            tokio::time::sleep(Duration::from_secs(5)).await;
        }
        _ => panic!("usage: oversize recv|send PORT LIMIT|MIB"),
    }
}
