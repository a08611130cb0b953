//! MCAP recordings of protocol traffic: write, read, replay.
//!
//! A recording holds the exact payload bytes of every sample with its Zenoh key expression: one
//! MCAP channel per (key, encoding) with `topic` = the key, `message_encoding` = `json` or `cbor`
//! and channel metadata `encoding` = the MIME type (`application/json`, `application/cbor`).
//! Each MCAP message has `log_time` = receive time at the recorder and `publish_time` = the
//! capture time (`stamp_ns` of the payload when it decodes, else the receive time), both ns
//! since the Unix epoch. Foxglove Studio and the `mcap` Python package read these files.

use std::collections::{BTreeMap, HashMap};
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use sarmap_protocol::{Encoding, KeyExpr, Message, ProtocolError, decode_message, encode_message};

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// MCAP format error.
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A time cannot be stored (MCAP times are unsigned).
    #[error("{what} {value} ns is negative; MCAP stores times as unsigned ns since the epoch")]
    NegativeTime {
        /// Which time.
        what: &'static str,
        /// Value.
        value: i64,
    },
    /// A channel's encoding is not one sarmap knows.
    #[error("channel {topic:?}: unknown message encoding {encoding:?} (expected json or cbor)")]
    UnknownEncoding {
        /// Channel topic.
        topic: String,
        /// Its encoding.
        encoding: String,
    },
    /// Message could not be encoded or its key built.
    #[error("protocol: {0}")]
    Protocol(#[from] ProtocolError),
}

/// One recorded sample.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    /// Zenoh key expression it was published on.
    pub key: String,
    /// Exact payload bytes.
    pub payload: Vec<u8>,
    /// Payload encoding.
    pub encoding: Encoding,
    /// Receive time at the recorder, ns since the epoch (MCAP `log_time`).
    pub recv_ns: i64,
    /// Capture time, ns since the epoch (MCAP `publish_time`).
    pub stamp_ns: i64,
}

impl Record {
    /// A record of a message as it would go on the wire.
    pub fn from_message(
        mission: &str,
        msg: &Message,
        encoding: Encoding,
        recv_ns: i64,
    ) -> Result<Record, RecordError> {
        Ok(Record {
            key: KeyExpr::for_message(mission, msg)?.to_string(),
            payload: encode_message(msg, encoding)?,
            encoding,
            recv_ns,
            stamp_ns: msg.stamp_ns(),
        })
    }

    /// A record of a raw sample; the capture time is read from the payload when it decodes.
    pub fn from_raw(
        key: &str,
        payload: Vec<u8>,
        encoding: Option<Encoding>,
        recv_ns: i64,
    ) -> Record {
        let encoding = encoding.unwrap_or_else(|| Encoding::sniff(&payload));
        let stamp_ns =
            decode_message(key, &payload, Some(encoding)).map_or(recv_ns, |(_, m)| m.stamp_ns());
        Record {
            key: key.to_string(),
            payload,
            encoding,
            recv_ns,
            stamp_ns,
        }
    }

    /// Decodes and validates the payload.
    pub fn decode(&self) -> Result<Message, ProtocolError> {
        decode_message(&self.key, &self.payload, Some(self.encoding)).map(|(_, m)| m)
    }
}

fn mcap_encoding(e: Encoding) -> &'static str {
    match e {
        Encoding::Json => "json",
        Encoding::Cbor => "cbor",
    }
}

/// Writes records into an MCAP stream.
pub struct RecordWriter<W: Write + Seek> {
    inner: mcap::Writer<W>,
    channels: HashMap<(String, Encoding), u16>,
    seq: HashMap<u16, u32>,
    count: u64,
}

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecordingSummary {
    /// Messages written.
    pub messages: u64,
    /// Channels (distinct keys × encodings).
    pub channels: usize,
}

impl RecordWriter<BufWriter<std::fs::File>> {
    /// Creates (truncates) a recording file.
    pub fn create(path: &Path) -> Result<Self, RecordError> {
        let f = std::fs::File::create(path).map_err(|source| RecordError::Io {
            path: path.display().to_string(),
            source,
        })?;
        RecordWriter::new(BufWriter::new(f))
    }
}

impl<W: Write + Seek> RecordWriter<W> {
    /// Starts a recording on any seekable writer.
    pub fn new(w: W) -> Result<Self, RecordError> {
        let opts = mcap::WriteOptions::new().profile("sarmap");
        Ok(RecordWriter {
            inner: opts.create(w)?,
            channels: HashMap::new(),
            seq: HashMap::new(),
            count: 0,
        })
    }

    /// Appends one record.
    pub fn write(&mut self, r: &Record) -> Result<(), RecordError> {
        let log_time = u64::try_from(r.recv_ns).map_err(|_| RecordError::NegativeTime {
            what: "recv_ns",
            value: r.recv_ns,
        })?;
        let publish_time = u64::try_from(r.stamp_ns).map_err(|_| RecordError::NegativeTime {
            what: "stamp_ns",
            value: r.stamp_ns,
        })?;
        let id = match self.channels.get(&(r.key.clone(), r.encoding)) {
            Some(id) => *id,
            None => {
                let meta =
                    BTreeMap::from([("encoding".to_string(), r.encoding.mime().to_string())]);
                let id = self
                    .inner
                    .add_channel(0, &r.key, mcap_encoding(r.encoding), &meta)?;
                self.channels.insert((r.key.clone(), r.encoding), id);
                id
            }
        };
        let seq = self.seq.entry(id).or_insert(0);
        *seq = seq.wrapping_add(1);
        self.inner.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: *seq,
                log_time,
                publish_time,
            },
            &r.payload,
        )?;
        self.count += 1;
        Ok(())
    }

    /// Appends a message, encoded as it would be on the wire.
    pub fn write_message(
        &mut self,
        mission: &str,
        msg: &Message,
        encoding: Encoding,
        recv_ns: i64,
    ) -> Result<(), RecordError> {
        self.write(&Record::from_message(mission, msg, encoding, recv_ns)?)
    }

    /// Writes the summary and index; the file is complete after this.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordError> {
        self.inner.finish()?;
        Ok(RecordingSummary {
            messages: self.count,
            channels: self.channels.len(),
        })
    }
}

/// Writes `(recv_ns, message)` pairs (e.g. a simulated run) into a recording file.
pub fn write_messages<'a>(
    path: &Path,
    mission: &str,
    messages: impl IntoIterator<Item = (i64, &'a Message)>,
    encoding: Encoding,
) -> Result<RecordingSummary, RecordError> {
    let mut w = RecordWriter::create(path)?;
    for (t, m) in messages {
        w.write_message(mission, m, encoding, t)?;
    }
    w.finish()
}

/// Reads every record of an MCAP byte buffer in log-time (receive-time) order; records with the
/// same log time keep file order.
pub fn read_bytes(bytes: &[u8]) -> Result<Vec<Record>, RecordError> {
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(bytes)? {
        let m = m?;
        let encoding = match m.channel.message_encoding.as_str() {
            "json" => Encoding::Json,
            "cbor" => Encoding::Cbor,
            other => {
                return Err(RecordError::UnknownEncoding {
                    topic: m.channel.topic.clone(),
                    encoding: other.to_string(),
                });
            }
        };
        out.push(Record {
            key: m.channel.topic.clone(),
            payload: m.data.into_owned(),
            encoding,
            recv_ns: i64::try_from(m.log_time).unwrap_or(i64::MAX),
            stamp_ns: i64::try_from(m.publish_time).unwrap_or(i64::MAX),
        });
    }
    out.sort_by_key(|r| r.recv_ns);
    Ok(out)
}

/// Reads a recording file (see [`read_bytes`]).
pub fn read(path: &Path) -> Result<Vec<Record>, RecordError> {
    let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
        path: path.display().to_string(),
        source,
    })?;
    read_bytes(&bytes)
}

/// Decodes every record into `(recv_ns, message)`; records that fail validation are counted, not
/// fatal (a recording of a live mission may hold what a faulty agent sent).
pub fn decode_all(records: &[Record]) -> (Vec<(i64, Message)>, usize) {
    let mut bad = 0;
    let msgs = records
        .iter()
        .filter_map(|r| match r.decode() {
            Ok(m) => Some((r.recv_ns, m)),
            Err(_) => {
                bad += 1;
                None
            }
        })
        .collect();
    (msgs, bad)
}
