//! MCAP recordings of protocol traffic: write, read, replay.
//!
//! A recording holds the exact payload bytes of every sample with its Zenoh key expression: one
//! MCAP channel per (key, encoding) with `topic` = the key, `message_encoding` = `json` or `cbor`
//! and channel metadata `encoding` = the MIME type (`application/json`, `application/cbor`).
//! Each MCAP message has `log_time` = receive time at the recorder and `publish_time` = the
//! capture time (`stamp_ns` of the payload when it decodes, else the receive time), both ns
//! since the Unix epoch. Foxglove Studio and the `mcap` Python package read these files.
//!
//! Every channel on a sarmap key has a schema: `jsonschema`, named `sarmap.<Type>`, holding the
//! protocol's JSON Schema of that message (the same for its CBOR channels). With
//! [`RecordWriter::with_foxglove`] the writer adds JSON channels under `/foxglove/` that
//! Foxglove's 3D and Map panels draw (`foxglove.FrameTransform`, `foxglove.LocationFix`,
//! `foxglove.SceneUpdate`); readers here skip them and the server's `@server/` outputs, which
//! are views of the robot traffic, not part of it.

use std::collections::{BTreeMap, HashMap};
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use sarmap_protocol::{Encoding, KeyExpr, Message, ProtocolError, decode_message, encode_message};

mod schemas;
pub use schemas::{
    Derived, FOXGLOVE_PREFIX, foxglove_schema, from_pose, from_victims, schema_of_key,
};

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
    /// A record's fields do not fit in it.
    #[error("MCAP {record} record: {detail}")]
    BadRecord {
        /// Record kind.
        record: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// A record or chunk claims more bytes than any recording sarmap reads holds (a corrupt or
    /// hostile file): refused before anything is allocated for it.
    #[error(
        "MCAP record near byte {offset} claims {size} bytes, beyond the limit of {MAX_CHUNK_BYTES}: a corrupt or truncated recording"
    )]
    ChunkTooLarge {
        /// Byte offset in the file where the reader was.
        offset: usize,
        /// Size the record claims (a chunk's decompressed contents included).
        size: u64,
    },
}

/// Largest record a recording may hold, a chunk's decompressed contents included (256 MiB;
/// the writer's chunks are about 1 MiB). `mcap`'s message stream reserves whatever length a
/// record inside a chunk claims, so one corrupt length aborted the process on allocation (found
/// by `fuzz/record_bytes`); the reader below bounds every record first.
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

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
    derived_channels: HashMap<String, u16>,
    schemas: HashMap<&'static str, u16>,
    protocol_schemas: Option<Vec<(&'static str, serde_json::Value)>>,
    seq: HashMap<u16, u32>,
    count: u64,
    derived: u64,
    foxglove: bool,
}

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecordingSummary {
    /// Messages written.
    pub messages: u64,
    /// Channels (distinct keys × encodings).
    pub channels: usize,
    /// Foxglove view messages written besides (see [`RecordWriter::with_foxglove`]).
    pub derived: u64,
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
            derived_channels: HashMap::new(),
            schemas: HashMap::new(),
            protocol_schemas: None,
            seq: HashMap::new(),
            count: 0,
            derived: 0,
            foxglove: false,
        })
    }

    /// Also writes Foxglove views of poses and victim snapshots (channels under `/foxglove/`).
    pub fn with_foxglove(mut self, on: bool) -> Self {
        self.foxglove = on;
        self
    }

    /// The id of schema `name`, added on first use with the document `make` gives.
    fn schema(
        &mut self,
        name: &'static str,
        make: impl FnOnce(&mut Self) -> Option<serde_json::Value>,
    ) -> Result<u16, RecordError> {
        if let Some(id) = self.schemas.get(name) {
            return Ok(*id);
        }
        let Some(doc) = make(self) else { return Ok(0) };
        let data = serde_json::to_vec(&doc).map_err(|e| RecordError::BadRecord {
            record: "schema",
            detail: format!("{name}: {e}"),
        })?;
        let id = self.inner.add_schema(name, "jsonschema", &data)?;
        self.schemas.insert(name, id);
        Ok(id)
    }

    fn next_seq(&mut self, id: u16) -> u32 {
        let seq = self.seq.entry(id).or_insert(0);
        *seq = seq.wrapping_add(1);
        *seq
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
                let schema = match schema_of_key(&r.key) {
                    Some((name, stem)) => self.schema(name, |w| {
                        w.protocol_schemas
                            .get_or_insert_with(sarmap_protocol::all_schemas)
                            .iter()
                            .find(|(s, _)| *s == stem)
                            .map(|(_, d)| d.clone())
                    })?,
                    None => 0,
                };
                let id =
                    self.inner
                        .add_channel(schema, &r.key, mcap_encoding(r.encoding), &meta)?;
                self.channels.insert((r.key.clone(), r.encoding), id);
                id
            }
        };
        let sequence = self.next_seq(id);
        self.inner.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence,
                log_time,
                publish_time,
            },
            &r.payload,
        )?;
        self.count += 1;
        if self.foxglove {
            for d in derive(r) {
                self.write_derived(&d, log_time, publish_time)?;
            }
        }
        Ok(())
    }

    fn write_derived(
        &mut self,
        d: &Derived,
        log_time: u64,
        publish_time: u64,
    ) -> Result<(), RecordError> {
        let id = match self.derived_channels.get(&d.topic) {
            Some(id) => *id,
            None => {
                let schema = self.schema(d.schema, |_| foxglove_schema(d.schema))?;
                let id = self
                    .inner
                    .add_channel(schema, &d.topic, "json", &BTreeMap::new())?;
                self.derived_channels.insert(d.topic.clone(), id);
                id
            }
        };
        let body = serde_json::to_vec(&d.body).map_err(|e| RecordError::BadRecord {
            record: "message",
            detail: format!("{}: {e}", d.topic),
        })?;
        let sequence = self.next_seq(id);
        self.inner.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence,
                log_time,
                publish_time,
            },
            &body,
        )?;
        self.derived += 1;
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
            derived: self.derived,
        })
    }
}

/// Foxglove views of one record: a pose's transform and fix, a victim snapshot's scene. A payload
/// that does not decode gets none (it is still recorded as it came).
fn derive(r: &Record) -> Vec<Derived> {
    if r.key.ends_with("/@server/victims") {
        let snap: Result<sarmap_protocol::VictimsSnapshot, _> = match r.encoding {
            Encoding::Json => serde_json::from_slice(&r.payload).map_err(|e| e.to_string()),
            Encoding::Cbor => {
                ciborium::from_reader(r.payload.as_slice()).map_err(|e| e.to_string())
            }
        };
        return snap.map(|s| vec![from_victims(&s)]).unwrap_or_default();
    }
    match r.decode() {
        Ok(Message::Pose(p)) => from_pose(&p),
        _ => vec![],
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

/// Feeds every record of an MCAP byte buffer (chunks opened) to `f` as `(opcode, body)`, every
/// record bounded by [`MAX_CHUNK_BYTES`] before anything is allocated for it.
fn scan(
    bytes: &[u8],
    mut f: impl FnMut(u8, &[u8]) -> Result<(), RecordError>,
) -> Result<(), RecordError> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let limit = usize::try_from(MAX_CHUNK_BYTES).unwrap_or(usize::MAX);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_record_length_limit(limit),
    );
    let mut rest = bytes;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            Ok(LinearReadEvent::Record { data, opcode }) => f(opcode, data)?,
            Err(
                mcap::McapError::RecordTooLarge { len: size, .. }
                | mcap::McapError::ChunkTooLarge(size)
                | mcap::McapError::ChunkBufferTooLarge(size),
            ) => {
                return Err(RecordError::ChunkTooLarge {
                    offset: bytes.len() - rest.len(),
                    size,
                });
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// Reads every record of an MCAP byte buffer in log-time (receive-time) order; records with the
/// same log time keep file order.
pub fn read_bytes(bytes: &[u8]) -> Result<Vec<Record>, RecordError> {
    let mut channels: std::collections::HashMap<u16, (String, String)> = Default::default();
    // Views (Foxglove channels, the server's outputs): not robot traffic.
    let mut views: std::collections::HashSet<u16> = Default::default();
    let mut out = Vec::new();
    scan(bytes, |opcode, data| {
        match opcode {
            OP_CHANNEL => {
                let c = parse_channel(data)?;
                if c.1.starts_with(FOXGLOVE_PREFIX) || c.1.contains("/@server/") {
                    views.insert(c.0);
                } else {
                    channels.insert(c.0, (c.1, c.2));
                }
            }
            OP_MESSAGE => {
                let m = parse_message(data)?;
                if views.contains(&m.channel) {
                    return Ok(());
                }
                let (topic, encoding) = channels
                    .get(&m.channel)
                    .ok_or(mcap::McapError::UnknownChannel(m.sequence, m.channel))?;
                let encoding = match encoding.as_str() {
                    "json" => Encoding::Json,
                    "cbor" => Encoding::Cbor,
                    other => {
                        return Err(RecordError::UnknownEncoding {
                            topic: topic.clone(),
                            encoding: other.to_string(),
                        });
                    }
                };
                out.push(Record {
                    key: topic.clone(),
                    payload: m.data.to_vec(),
                    encoding,
                    recv_ns: i64::try_from(m.log_time).unwrap_or(i64::MAX),
                    stamp_ns: i64::try_from(m.publish_time).unwrap_or(i64::MAX),
                });
            }
            // Schemas, indexes, statistics, metadata: nothing sarmap reads.
            _ => {}
        }
        Ok(())
    })?;
    out.sort_by_key(|r| r.recv_ns);
    Ok(out)
}

/// One message of any MCAP file (a ROS 2 bag, another tool's recording), with its channel's
/// topic, message encoding and schema name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AnyMessage {
    /// Channel topic.
    pub topic: String,
    /// Channel message encoding (`cdr`, `json`, …).
    pub encoding: String,
    /// Schema name (`sensor_msgs/msg/CameraInfo`, …); empty without a schema.
    pub schema: String,
    /// MCAP `log_time`, ns.
    pub log_ns: i64,
    /// Payload.
    pub data: Vec<u8>,
}

/// Reads every message of any MCAP buffer in log-time order, with the same bounds as
/// [`read_bytes`]; nothing is interpreted.
pub fn read_any(bytes: &[u8]) -> Result<Vec<AnyMessage>, RecordError> {
    let mut schemas: std::collections::HashMap<u16, String> = Default::default();
    let mut channels: std::collections::HashMap<u16, (String, String, u16)> = Default::default();
    let mut out = Vec::new();
    scan(bytes, |opcode, data| {
        match opcode {
            OP_SCHEMA => {
                let mut f = Fields {
                    rest: data,
                    record: "schema",
                };
                let id = f.u16()?;
                schemas.insert(id, f.string()?);
            }
            OP_CHANNEL => {
                let (id, topic, encoding, schema) = parse_channel(data)?;
                channels.insert(id, (topic, encoding, schema));
            }
            OP_MESSAGE => {
                let m = parse_message(data)?;
                let (topic, encoding, schema) = channels
                    .get(&m.channel)
                    .ok_or(mcap::McapError::UnknownChannel(m.sequence, m.channel))?;
                out.push(AnyMessage {
                    topic: topic.clone(),
                    encoding: encoding.clone(),
                    schema: schemas.get(schema).cloned().unwrap_or_default(),
                    log_ns: i64::try_from(m.log_time).unwrap_or(i64::MAX),
                    data: m.data.to_vec(),
                });
            }
            _ => {}
        }
        Ok(())
    })?;
    out.sort_by_key(|m| m.log_ns);
    Ok(out)
}

const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;

/// A message record's fields (MCAP spec: channel id u16, sequence u32, log and publish time
/// u64, then the payload).
struct RawMessage<'a> {
    channel: u16,
    sequence: u32,
    log_time: u64,
    publish_time: u64,
    data: &'a [u8],
}

/// Little-endian field reader over one record that never reads or allocates past it.
struct Fields<'a> {
    rest: &'a [u8],
    record: &'static str,
}

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], RecordError> {
        if n > self.rest.len() {
            return Err(RecordError::BadRecord {
                record: self.record,
                detail: format!("a field needs {n} bytes, {} left", self.rest.len()),
            });
        }
        let (a, b) = self.rest.split_at(n);
        self.rest = b;
        Ok(a)
    }
    fn u16(&mut self) -> Result<u16, RecordError> {
        Ok(u16::from_le_bytes(
            self.take(2)?.try_into().unwrap_or_default(),
        ))
    }
    fn u32(&mut self) -> Result<u32, RecordError> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().unwrap_or_default(),
        ))
    }
    fn u64(&mut self) -> Result<u64, RecordError> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().unwrap_or_default(),
        ))
    }
    fn string(&mut self) -> Result<String, RecordError> {
        let n = self.u32()? as usize;
        let b = self.take(n)?;
        String::from_utf8(b.to_vec()).map_err(|_| RecordError::BadRecord {
            record: self.record,
            detail: "a string is not UTF-8".into(),
        })
    }
}

/// A channel record's id, topic and message encoding. Parsed here, not by `mcap`: its parser
/// allocates whatever a string's length prefix claims before checking the record holds it
/// (3.8 GB for a 100-byte record, found by `fuzz/record_bytes`).
fn parse_channel(data: &[u8]) -> Result<(u16, String, String, u16), RecordError> {
    let mut f = Fields {
        rest: data,
        record: "channel",
    };
    let id = f.u16()?;
    let schema = f.u16()?;
    let topic = f.string()?;
    let encoding = f.string()?;
    Ok((id, topic, encoding, schema))
}

fn parse_message(data: &[u8]) -> Result<RawMessage<'_>, RecordError> {
    let mut f = Fields {
        rest: data,
        record: "message",
    };
    Ok(RawMessage {
        channel: f.u16()?,
        sequence: f.u32()?,
        log_time: f.u64()?,
        publish_time: f.u64()?,
        data: f.rest,
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_string_longer_than_its_record_is_refused_before_allocating() {
        // id, schema id, then a topic claiming 4 GB with two bytes behind it.
        let mut rec = vec![1, 0, 0, 0];
        rec.extend(0xFFFF_FFF0u32.to_le_bytes());
        rec.extend(b"ab");
        match parse_channel(&rec) {
            Err(RecordError::BadRecord { record, detail }) => {
                assert_eq!(record, "channel");
                assert!(detail.contains("4294967280 bytes, 2 left"), "{detail}");
            }
            other => panic!("{other:?}"),
        }
        // A well-formed one parses.
        let mut rec = vec![7, 0, 0, 0];
        for s in ["sarmap/@v1/m/ugv/pose", "cbor"] {
            rec.extend((s.len() as u32).to_le_bytes());
            rec.extend(s.as_bytes());
        }
        rec.extend(0u32.to_le_bytes());
        let (id, topic, enc, _) = parse_channel(&rec).unwrap();
        assert_eq!(
            (id, topic.as_str(), enc.as_str()),
            (7, "sarmap/@v1/m/ugv/pose", "cbor")
        );
    }
}
