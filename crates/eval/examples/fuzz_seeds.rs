//! Writes the seed corpus of the protocol fuzz targets (`fuzz/`, deploy/fuzz.sh): one message of
//! every kind from a simulated mission, in each encoding, prefixed with the target's selector
//! byte, and a short MCAP recording of them.
//! `cargo run -p sarmap-eval --example fuzz_seeds -- fuzz/seeds`
#![allow(clippy::unwrap_used)]

use sarmap_protocol::{Encoding, Message, encode_message};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::path::PathBuf::from(std::env::args().nth(1).ok_or("usage: OUT_DIR")?);
    let dm = out.join("decode_message");
    let rec = out.join("record_bytes");
    std::fs::create_dir_all(&dm)?;
    std::fs::create_dir_all(&rec)?;
    let mut s = sarmap_sim::Scenario::builtin("disaster-site")?;
    s.duration_s = 35.0;
    s.markers.retain(|m| m.drop_s < 35.0);
    let run = s.generate(0)?;
    // The decode_message target's key list (fuzz/fuzz_targets/decode_message.rs).
    let keys = include_str!("../../../fuzz/fuzz_targets/decode_message.rs");
    let keys: Vec<&str> = keys
        .lines()
        .filter_map(|l| l.trim().strip_prefix("\"sarmap/")?.strip_suffix("\","))
        .collect();
    let slot = |m: &Message| -> Option<u8> {
        let k = sarmap_protocol::KeyExpr::for_message(&run.mission, m)
            .ok()?
            .to_string();
        keys.iter()
            .position(|x| format!("sarmap/{x}") == k)
            .map(|i| i as u8)
    };
    let mut kept: Vec<(i64, Message)> = Vec::new();
    for (t, m) in &run.messages {
        // Two messages on each key.
        let Some(k) = slot(m) else { continue };
        if kept.iter().filter(|(_, x)| slot(x) == Some(k)).count() < 2 {
            kept.push((*t, m.clone()));
        }
    }
    for (i, (_, m)) in kept.iter().enumerate() {
        let slot = |m: &Message| slot(m).unwrap_or(0);
        for (e, sel) in [(Encoding::Json, 1u8 << 6), (Encoding::Cbor, 2u8 << 6)] {
            let mut bytes = vec![sel | slot(m)];
            bytes.extend(encode_message(m, e)?);
            std::fs::write(dm.join(format!("{i:02}-{e:?}.bin")), bytes)?;
        }
    }
    sarmap_record::write_messages(
        &rec.join("short.mcap"),
        &run.mission,
        kept.iter().map(|(t, m)| (*t, m)),
        Encoding::Cbor,
    )?;
    println!("{} messages seeded into {}", kept.len(), out.display());
    Ok(())
}
