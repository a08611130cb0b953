//! Zenoh transport for sarmap: session configuration, typed publishing and non-blocking
//! subscription with counted drops.
//!
//! Defaults suit the field: peer mode with multicast scouting off (multicast is unreliable over
//! WiFi) and explicit endpoints; `CongestionControl::Block` for data that must not be lost
//! (camera models, poses, markers) and `Drop` for high-rate detection frames when the caller asks
//! for it, so a congested radio link sheds load instead of stalling the robot.

use sarmap_protocol::{Encoding, KeyExpr, Message, ProtocolError, encode, encode_message};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use thiserror::Error;
use tokio::sync::mpsc;
use zenoh::qos::CongestionControl;

pub use zenoh;

mod access;
mod fair;
pub use access::{
    AccessControlConfig, AccessPolicy, AuthConfig, DEFAULT_MAX_MESSAGE_BYTES, MIN_MESSAGE_BYTES,
    TlsConfig,
};
pub use fair::{FairLimits, FairQueue, ShedHook};

/// Log directive both binaries add to their filter: Zenoh logs its whole configuration at debug
/// level when a session opens, the user/password of `[zenoh.auth]` in clear among it.
pub const CONFIG_LOG_CAP: &str = "zenoh::api::session=info";

/// Errors of the transport layer.
#[derive(Debug, Error)]
pub enum BusError {
    /// The Zenoh configuration was refused.
    #[error("zenoh configuration key `{key}` = {value}: {detail}")]
    Config {
        /// Configuration key.
        key: String,
        /// Value given.
        value: String,
        /// Zenoh's message.
        detail: String,
    },
    /// Opening the session failed (endpoint in use, unreachable router, …).
    #[error("opening zenoh session ({mode}, listen {listen:?}, connect {connect:?}): {detail}")]
    Open {
        /// Mode.
        mode: String,
        /// Listen endpoints.
        listen: Vec<String>,
        /// Connect endpoints.
        connect: Vec<String>,
        /// Zenoh's message.
        detail: String,
    },
    /// A put or declaration failed.
    #[error("zenoh {op} on {key}: {detail}")]
    Zenoh {
        /// Operation.
        op: &'static str,
        /// Key expression.
        key: String,
        /// Zenoh's message.
        detail: String,
    },
    /// A `[zenoh]` setting is missing, inconsistent or names a file that cannot be read.
    #[error("config key `{key}`: {detail}")]
    Setting {
        /// Key, with its table (`zenoh.tls.certificate`).
        key: String,
        /// What is wrong (never a key's or password's content).
        detail: String,
    },
    /// The message could not be keyed or encoded.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
}

/// Zenoh session settings (the `[zenoh]` table of the server and agent configs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusConfig {
    /// `peer` (default) or `client` (through a router).
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`. Empty: Zenoh picks none (pure client).
    pub listen: Vec<String>,
    /// Endpoints (peers or routers) to connect to, e.g. `tcp/192.168.1.10:7447`.
    pub connect: Vec<String>,
    /// Multicast scouting; off by default because it is unreliable over field WiFi.
    pub multicast_scouting: bool,
    /// Largest Zenoh message this node reassembles, bytes (Zenoh's
    /// `transport/link/rx/max_message_size`); larger ones are dropped by Zenoh while they arrive.
    pub max_message_bytes: usize,
    /// Certificates for `tls/…` endpoints.
    pub tls: TlsConfig,
    /// User/password authentication.
    pub auth: AuthConfig,
    /// Access control (who may publish and read what).
    pub access_control: AccessControlConfig,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: vec![],
            multicast_scouting: false,
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            tls: TlsConfig::default(),
            auth: AuthConfig::default(),
            access_control: AccessControlConfig::default(),
        }
    }
}

/// A TCP port on 127.0.0.1 that is free right now (the OS's choice), for loopback endpoints
/// ([`BusConfig::loopback`]) in tests, benches and the built-in mission.
pub fn free_loopback_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

impl BusConfig {
    /// A loopback peer listening on `port` and connecting to `peers` (used by tests and the
    /// built-in simulated mission).
    pub fn loopback(port: u16, peers: &[u16]) -> Self {
        BusConfig {
            mode: "peer".into(),
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            connect: peers.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect(),
            ..BusConfig::default()
        }
    }

    /// Checks the settings Zenoh would only refuse when the session opens, or never (a `tls/…`
    /// endpoint without certificates, an unreadable key file, access control that could match
    /// no robot), naming the key at fault.
    pub fn check(&self) -> Result<(), BusError> {
        access::check(self)
    }

    fn to_zenoh(&self, policy: Option<&AccessPolicy>) -> Result<zenoh::Config, BusError> {
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value).map_err(|e| BusError::Config {
                key: key.to_string(),
                value: value.clone(),
                detail: e.to_string(),
            })
        };
        let json = |v: &Vec<String>| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        set(&mut c, "mode", format!("\"{}\"", self.mode))?;
        set(
            &mut c,
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        set(&mut c, "listen/endpoints", json(&self.listen))?;
        set(&mut c, "connect/endpoints", json(&self.connect))?;
        access::apply(self, policy, &mut c)?;
        Ok(c)
    }
}

/// Opens a Zenoh session with `cfg` (a robot, a tool: no generated access control; a
/// `zenoh.access_control.file` still applies).
pub async fn open(cfg: &BusConfig) -> Result<zenoh::Session, BusError> {
    open_with_access(cfg, None).await
}

/// Opens a Zenoh session with `cfg`; with `zenoh.access_control.enabled`, Zenoh enforces the
/// rules generated from `policy` (the server's robots) on every remote peer.
pub async fn open_with_access(
    cfg: &BusConfig,
    policy: Option<&AccessPolicy>,
) -> Result<zenoh::Session, BusError> {
    cfg.check()?;
    let zc = cfg.to_zenoh(policy)?;
    zenoh::open(zc).await.map_err(|e| BusError::Open {
        mode: cfg.mode.clone(),
        listen: cfg.listen.clone(),
        connect: cfg.connect.clone(),
        // A Zenoh client refuses to open without its router, where a peer would keep trying.
        detail: if cfg.mode == "client" {
            format!(
                "{e} (a client needs its router running: start zenohd first; under systemd \
                 order this unit after zenohd.service with Restart=always, deploy/mesh/)"
            )
        } else {
            e.to_string()
        },
    })
}

fn zenoh_encoding(e: Encoding) -> zenoh::bytes::Encoding {
    match e {
        Encoding::Json => zenoh::bytes::Encoding::APPLICATION_JSON,
        Encoding::Cbor => zenoh::bytes::Encoding::APPLICATION_CBOR,
    }
}

/// Publishes protocol messages of one mission.
#[derive(Clone)]
pub struct Publisher {
    session: zenoh::Session,
    mission: String,
    encoding: Encoding,
    drop_detections_when_congested: bool,
}

impl Publisher {
    /// A publisher for `mission` using `encoding`.
    pub fn new(session: zenoh::Session, mission: &str, encoding: Encoding) -> Self {
        Publisher {
            session,
            mission: mission.to_string(),
            encoding,
            drop_detections_when_congested: false,
        }
    }

    /// Lets Zenoh drop detection frames (never poses, cameras or markers) when the link is congested.
    pub fn drop_detections_when_congested(mut self, yes: bool) -> Self {
        self.drop_detections_when_congested = yes;
        self
    }

    /// The session.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Publishes one robot message on its key.
    pub async fn publish(&self, msg: &Message) -> Result<(), BusError> {
        let key = KeyExpr::for_message(&self.mission, msg)?.to_string();
        let payload = encode_message(msg, self.encoding)?;
        let cc = if self.drop_detections_when_congested && matches!(msg, Message::Detections(_)) {
            CongestionControl::Drop
        } else {
            CongestionControl::Block
        };
        self.put_raw(&key, payload, self.encoding, cc).await
    }

    /// Publishes any serialisable value (server snapshots) on `key`.
    pub async fn publish_value<T: Serialize>(&self, key: &str, value: &T) -> Result<(), BusError> {
        let payload = encode(value, self.encoding)?;
        self.put_raw(key, payload, self.encoding, CongestionControl::Drop)
            .await
    }

    /// Publishes raw bytes (replay of recordings keeps the exact payload).
    pub async fn put_raw(
        &self,
        key: &str,
        payload: Vec<u8>,
        encoding: Encoding,
        cc: CongestionControl,
    ) -> Result<(), BusError> {
        self.session
            .put(key, payload)
            .encoding(zenoh_encoding(encoding))
            .congestion_control(cc)
            .await
            .map_err(|e| BusError::Zenoh {
                op: "put",
                key: key.to_string(),
                detail: e.to_string(),
            })
    }
}

/// Waits until `session` knows of a subscriber matching `key` (its declaration has arrived, so
/// a put on `key` now reaches it), checking every 10 ms for at most `max`; returns whether one
/// did. A link being up is not enough: declarations cross it after the handshake.
pub async fn wait_for_subscriber(
    session: &zenoh::Session,
    key: &str,
    max: std::time::Duration,
) -> Result<bool, BusError> {
    let zerr = |op: &'static str, e: zenoh::Error| BusError::Zenoh {
        op,
        key: key.to_string(),
        detail: e.to_string(),
    };
    let publisher = session
        .declare_publisher(key.to_string())
        .await
        .map_err(|e| zerr("declare_publisher", e))?;
    let deadline = tokio::time::Instant::now() + max;
    loop {
        let status = publisher
            .matching_status()
            .await
            .map_err(|e| zerr("matching_status", e))?;
        if status.matching() {
            return Ok(true);
        }
        if tokio::time::Instant::now() >= deadline {
            return Ok(false);
        }
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
}

/// One payload as received, before decoding.
#[derive(Debug, Clone, PartialEq)]
pub struct RawSample {
    /// Key expression it arrived on.
    pub key: String,
    /// Exact payload bytes.
    pub payload: Vec<u8>,
    /// Encoding marked by the sender, if it is one sarmap speaks.
    pub encoding: Option<Encoding>,
    /// Receive time, ns since the Unix epoch.
    pub recv_ns: i64,
}

/// Counters of a [`subscribe`] queue.
#[derive(Debug, Default)]
pub struct QueueStats {
    /// Samples handed to the queue.
    pub received: AtomicU64,
    /// Samples dropped because the consumer was behind (queue full).
    pub dropped: AtomicU64,
}

/// Current wall-clock time in ns since the Unix epoch.
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// A live subscription; dropping it undeclares the subscriber.
pub struct Subscription {
    /// Received samples, in arrival order.
    pub rx: mpsc::Receiver<RawSample>,
    /// Queue counters.
    pub stats: Arc<QueueStats>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

/// Subscribes to `selector` with a bounded queue of `capacity` samples.
///
/// The Zenoh callback never blocks: when the consumer is behind, the newest sample is dropped
/// and counted, so a slow consumer cannot stall Zenoh's network threads (and with them every
/// other subscriber in the process).
pub async fn subscribe(
    session: &zenoh::Session,
    selector: &str,
    capacity: usize,
) -> Result<Subscription, BusError> {
    let (tx, rx) = mpsc::channel(capacity.max(1));
    let stats = Arc::new(QueueStats::default());
    let st = stats.clone();
    let sub = session
        .declare_subscriber(selector)
        .callback(move |sample| {
            st.received.fetch_add(1, Ordering::Relaxed);
            let raw = RawSample {
                key: sample.key_expr().as_str().to_string(),
                payload: sample.payload().to_bytes().into_owned(),
                encoding: Encoding::from_mime(&sample.encoding().to_string()),
                recv_ns: now_ns(),
            };
            if tx.try_send(raw).is_err() {
                st.dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .map_err(|e| BusError::Zenoh {
            op: "declare_subscriber",
            key: selector.to_string(),
            detail: e.to_string(),
        })?;
    Ok(Subscription {
        rx,
        stats,
        _sub: sub,
    })
}

impl Drop for FairSubscription {
    fn drop(&mut self) {
        self.queue.close();
    }
}

/// Subscribes to `selector` into a [`FairQueue`] with `limits`: per robot and topic lanes, so
/// overload sheds the oldest frames of the robots sending most (each shed sample is reported
/// to `on_shed`). The callback never blocks Zenoh's threads.
pub async fn subscribe_fair(
    session: &zenoh::Session,
    selector: &str,
    limits: FairLimits,
    on_shed: ShedHook,
) -> Result<FairSubscription, BusError> {
    subscribe_fair_many(session, &[selector.to_string()], limits, on_shed).await
}

/// [`subscribe_fair`] to several selectors into one queue (a base station of a mesh subscribes
/// to its own robots only, so the routers forward it nothing else).
pub async fn subscribe_fair_many(
    session: &zenoh::Session,
    selectors: &[String],
    limits: FairLimits,
    on_shed: ShedHook,
) -> Result<FairSubscription, BusError> {
    let stats = Arc::new(QueueStats::default());
    let queue = Arc::new(FairQueue::new(limits, stats.clone(), on_shed));
    let mut subs = Vec::with_capacity(selectors.len());
    for selector in selectors {
        let q = queue.clone();
        let sub = session
            .declare_subscriber(selector)
            .callback(move |sample| {
                q.push(RawSample {
                    key: sample.key_expr().as_str().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                    encoding: Encoding::from_mime(&sample.encoding().to_string()),
                    recv_ns: now_ns(),
                });
            })
            .await
            .map_err(|e| BusError::Zenoh {
                op: "declare_subscriber",
                key: selector.to_string(),
                detail: e.to_string(),
            })?;
        subs.push(sub);
    }
    Ok(FairSubscription {
        queue,
        stats,
        _subs: subs,
    })
}

/// A [`FairQueue`] fed by Zenoh subscriptions; dropping it undeclares them and closes the queue.
pub struct FairSubscription {
    /// The queue Zenoh's callback fills.
    pub queue: Arc<FairQueue>,
    /// Queue counters (`dropped` counts every shed sample).
    pub stats: Arc<QueueStats>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}
