#![allow(clippy::unwrap_used)]
//! MCAP round trips keep exact bytes, keys and times.

use proptest::prelude::*;
use sarmap_protocol::Encoding;
use sarmap_record::{Record, RecordWriter, read, read_bytes, write_messages};
use sarmap_sim::Scenario;

#[test]
fn simulated_run_round_trips_exact_bytes_in_log_time_order() {
    let mut s = Scenario::builtin("cyberzoo-1.0").unwrap();
    s.duration_s = 3.0;
    let run = s.generate(5).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    for enc in [Encoding::Json, Encoding::Cbor] {
        let sum = write_messages(
            &path,
            &run.mission,
            run.messages.iter().map(|(t, m)| (*t, m)),
            enc,
        )
        .unwrap();
        assert_eq!(sum.messages as usize, run.messages.len());
        let back = read(&path).unwrap();
        assert_eq!(back.len(), run.messages.len());
        for (r, (t, m)) in back.iter().zip(&run.messages) {
            let want = Record::from_message(&run.mission, m, enc, *t).unwrap();
            assert_eq!(r, &want);
            assert_eq!(&r.decode().unwrap(), m);
        }
    }
}

#[test]
fn negative_times_are_refused_and_garbage_is_an_error() {
    let mut w = RecordWriter::new(std::io::Cursor::new(Vec::new())).unwrap();
    let r = Record {
        key: "sarmap/@v1/m/r/pose".into(),
        payload: b"{}".to_vec(),
        encoding: Encoding::Json,
        recv_ns: -1,
        stamp_ns: 0,
    };
    assert!(w.write(&r).unwrap_err().to_string().contains("negative"));
    assert!(read_bytes(b"not an mcap file").is_err());
}

proptest! {
    #[test]
    fn arbitrary_payloads_and_times_round_trip(
        recs in proptest::collection::vec((0u8..4, proptest::collection::vec(any::<u8>(), 0..200), 0i64..1_000_000, any::<bool>()), 1..30)
    ) {
        let mut buf = std::io::Cursor::new(Vec::new());
        let mut w = RecordWriter::new(&mut buf).unwrap();
        let mut want = Vec::new();
        for (k, p, t, cbor) in recs {
            let r = Record {
                key: format!("sarmap/@v1/m/r{k}/pose"),
                payload: p,
                encoding: if cbor { Encoding::Cbor } else { Encoding::Json },
                recv_ns: 1_000_000_000 + t,
                stamp_ns: 999_000_000 + t,
            };
            w.write(&r).unwrap();
            want.push(r);
        }
        w.finish().unwrap();
        let back = read_bytes(buf.get_ref()).unwrap();
        want.sort_by_key(|r| r.recv_ns);
        prop_assert_eq!(back, want);
    }
}

#[test]
fn a_record_claiming_an_absurd_length_is_refused_not_allocated() {
    // Found by fuzz/record_bytes: a real recording with one length inside a chunk mutated to
    // 0x0600_0000_0000_0009 bytes. The mcap crate's message stream reserved that much and the
    // process aborted; the reader must refuse it with a reason instead.
    let bytes = include_bytes!("data/corrupt-record-length.mcap");
    match read_bytes(bytes) {
        Err(sarmap_record::RecordError::ChunkTooLarge { size, .. }) => {
            assert!(size > sarmap_record::MAX_CHUNK_BYTES, "{size}")
        }
        other => panic!("expected ChunkTooLarge, got {other:?}"),
    }
}

#[test]
fn a_recording_that_ran_the_old_reader_out_of_memory_is_refused() {
    // Also found by fuzz/record_bytes: mcap's record parser allocated 3.8 GB for a channel
    // string's claimed length (libFuzzer's out-of-memory limit). Refused with a reason now.
    let bytes = include_bytes!("data/oversized-string-length.mcap");
    let r = read_bytes(bytes);
    assert!(
        matches!(
            r,
            Err(sarmap_record::RecordError::BadRecord { .. }
                | sarmap_record::RecordError::ChunkTooLarge { .. })
        ),
        "{r:?}"
    );
}
