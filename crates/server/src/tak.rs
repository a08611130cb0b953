//! Live Cursor-on-Target feed: the fused map pushed to TAK (ATAK, WinTAK, iTAK, TAK Server) as
//! it changes, over TCP, TLS (client certificate) or UDP (unicast or multicast).
//!
//! Design (docs/exports.md, "Live TAK feed"):
//! - One generator samples the map every `interval_ms` into a set of events keyed by uid (the
//!   same documents as `sarmap export --format cot`). Each output diffs that set against what it
//!   has sent on its current connection: a victim is re-sent when its document changed (moved,
//!   seen again, status, note), every event again every `refresh_s` (a TAK client that joined
//!   since, stale times pushed forward), and a victim that left the map or was cleared by the
//!   crew as a false alarm gets a TAK delete (`t-x-d-d`, `__forcedelete`).
//! - A connection that fails is retried with exponential backoff (1 s doubling to
//!   `max_backoff_s`); a new connection starts from nothing sent, so the server sees the whole
//!   map again. Nothing waits on a slow TAK server but its own output: the map and the other
//!   outputs go on.
//! - Every failure is counted by output and reason in `/metrics` and logged at its first
//!   occurrence per connection attempt series (not once per retry).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use sarmap_export::{CotEvent, CotOptions, MapView};
use sarmap_protocol::VictimStatus;
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncWrite, AsyncWriteExt};
use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::Shared;
use crate::config::ConfigError;

/// The `[tak]` table: where the live CoT feed goes and how often.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TakConfig {
    /// Destinations; none: no feed (the default).
    pub outputs: Vec<TakOutput>,
    /// How often the map is sampled for changes, milliseconds.
    pub interval_ms: u64,
    /// Every event is re-sent at least this often, seconds.
    pub refresh_s: f64,
    /// Time-to-live after last seen for detected and rescued victims and robots, seconds.
    pub stale_after_s: f64,
    /// Time-to-live after last seen for confirmed victims, seconds.
    pub confirmed_stale_after_s: f64,
    /// Send the robots as friendly units too.
    pub include_robots: bool,
    /// Longest wait between reconnection attempts, seconds.
    pub max_backoff_s: f64,
}

impl Default for TakConfig {
    fn default() -> Self {
        let cot = CotOptions::default();
        TakConfig {
            outputs: vec![],
            interval_ms: 1000,
            refresh_s: 30.0,
            stale_after_s: cot.stale_after_s,
            confirmed_stale_after_s: cot.confirmed_stale_after_s,
            include_robots: true,
            max_backoff_s: 30.0,
        }
    }
}

/// One destination of the feed (`[[tak.outputs]]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TakOutput {
    /// A TAK Server's plain streaming CoT input (usually port 8087).
    Tcp {
        /// `host:port`.
        address: String,
    },
    /// A TAK Server's TLS streaming input (usually port 8089), with a client certificate.
    Tls {
        /// `host:port`.
        address: String,
        /// PEM file of the CA(s) that signed the TAK server's certificate (its truststore).
        ca: PathBuf,
        /// PEM client certificate chain (TAK Server issues one per client).
        #[serde(default)]
        cert: Option<PathBuf>,
        /// PEM private key of `cert` (PKCS#8, SEC1 or PKCS#1).
        #[serde(default)]
        key: Option<PathBuf>,
        /// Name to check the server's certificate against (default: the host of `address`).
        #[serde(default)]
        server_name: Option<String>,
    },
    /// UDP datagrams, one event each: unicast, or multicast for a TAK network without a server
    /// (ATAK's mesh SA default is 239.2.3.1:6969).
    Udp {
        /// `host:port` or `group:port`.
        address: String,
        /// Multicast time-to-live (hops); 1 keeps the datagrams on the local network.
        #[serde(default = "one")]
        ttl: u32,
    },
}

fn one() -> u32 {
    1
}

impl TakOutput {
    /// `kind://address`: the output's label in metrics and logs.
    pub fn label(&self) -> String {
        match self {
            TakOutput::Tcp { address } => format!("tcp://{address}"),
            TakOutput::Tls { address, .. } => format!("tls://{address}"),
            TakOutput::Udp { address, .. } => format!("udp://{address}"),
        }
    }

    fn address(&self) -> &str {
        match self {
            TakOutput::Tcp { address }
            | TakOutput::Tls { address, .. }
            | TakOutput::Udp { address, .. } => address,
        }
    }
}

impl TakConfig {
    /// Checks values; the feed needs WGS84, so outputs without a mission origin are refused.
    pub fn check(&self, has_origin: bool) -> Result<(), ConfigError> {
        let bad = |key, value: String, reason| Err(ConfigError::Invalid { key, value, reason });
        if self.outputs.is_empty() {
            return Ok(());
        }
        if !has_origin {
            return bad(
                "tak.outputs",
                format!("{} outputs", self.outputs.len()),
                "CoT is WGS84 only: set `origin` (the mission's WGS84 origin) to feed TAK",
            );
        }
        if !(100..=60_000).contains(&self.interval_ms) {
            return bad(
                "tak.interval_ms",
                self.interval_ms.to_string(),
                "must be 100 to 60000",
            );
        }
        for (key, v, lo) in [
            ("tak.refresh_s", self.refresh_s, 1.0),
            ("tak.stale_after_s", self.stale_after_s, 1.0),
            (
                "tak.confirmed_stale_after_s",
                self.confirmed_stale_after_s,
                1.0,
            ),
            ("tak.max_backoff_s", self.max_backoff_s, 1.0),
        ] {
            if !(v.is_finite() && v >= lo && v <= 30.0 * 86_400.0) {
                return bad(key, v.to_string(), "must be 1 s to 30 days");
            }
        }
        for o in &self.outputs {
            if o.address()
                .rsplit_once(':')
                .is_none_or(|(h, p)| h.is_empty() || p.parse::<u16>().is_err())
            {
                return bad(
                    "tak.outputs.address",
                    o.address().to_owned(),
                    "must be host:port",
                );
            }
            match o {
                TakOutput::Tls { cert, key, .. } if cert.is_some() != key.is_some() => {
                    return bad(
                        "tak.outputs.cert",
                        o.label(),
                        "a client certificate needs both `cert` and `key`",
                    );
                }
                TakOutput::Udp { ttl, .. } if !(1..=255).contains(ttl) => {
                    return bad("tak.outputs.ttl", ttl.to_string(), "must be 1 to 255");
                }
                _ => {}
            }
        }
        Ok(())
    }
}

/// Feed counters of one output, for `/metrics`.
#[derive(Debug, Clone, Default)]
struct OutputStats {
    connected: bool,
    connects: u64,
    events: u64,
    deletes: u64,
    errors: BTreeMap<&'static str, u64>,
}

/// A metric family of the feed: name, type, help, value of one output.
type Series = (
    &'static str,
    &'static str,
    &'static str,
    fn(&OutputStats) -> u64,
);

/// Counters of every output.
#[derive(Debug, Default)]
pub struct TakStats {
    outputs: Mutex<BTreeMap<String, OutputStats>>,
    build_errors: std::sync::atomic::AtomicU64,
}

impl TakStats {
    fn with(&self, label: &str, f: impl FnOnce(&mut OutputStats)) {
        let mut m = self.outputs.lock().unwrap_or_else(|p| p.into_inner());
        f(m.entry(label.to_owned()).or_default());
    }

    /// Events sent to `label` so far (tests, status).
    pub fn events_sent(&self, label: &str) -> u64 {
        let m = self.outputs.lock().unwrap_or_else(|p| p.into_inner());
        m.get(label).map_or(0, |s| s.events)
    }

    /// Appends the `sarmap_tak_*` series.
    pub fn render(&self, out: &mut String) {
        use std::fmt::Write;
        let m = self.outputs.lock().unwrap_or_else(|p| p.into_inner());
        if m.is_empty() {
            return;
        }
        let esc = |s: &str| s.replace('\\', "\\\\").replace('"', "\\\"");
        let series: [Series; 4] = [
            (
                "sarmap_tak_connected",
                "gauge",
                "1 while the output is connected (UDP: while its socket is open).",
                |s| u64::from(s.connected),
            ),
            (
                "sarmap_tak_connects_total",
                "counter",
                "Connections made (the first and every reconnection).",
                |s| s.connects,
            ),
            (
                "sarmap_tak_events_sent_total",
                "counter",
                "CoT events written to the output (deletes included).",
                |s| s.events,
            ),
            (
                "sarmap_tak_deletes_sent_total",
                "counter",
                "TAK deletes sent: victims that left the map or were cleared as false alarms.",
                |s| s.deletes,
            ),
        ];
        for (name, kind, help, get) in series {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
            for (label, s) in m.iter() {
                let _ = writeln!(out, "{name}{{output=\"{}\"}} {}", esc(label), get(s));
            }
        }
        let _ = writeln!(
            out,
            "# HELP sarmap_tak_errors_total Feed failures by output and reason (connect, tls, write, resolve, socket).\n# TYPE sarmap_tak_errors_total counter"
        );
        for (label, s) in m.iter() {
            for (why, n) in &s.errors {
                let _ = writeln!(
                    out,
                    "sarmap_tak_errors_total{{output=\"{}\",reason=\"{why}\"}} {n}",
                    esc(label)
                );
            }
        }
        let _ = writeln!(
            out,
            "# HELP sarmap_tak_build_errors_total Map samples that could not be turned into CoT (a non-finite position); the feed keeps the previous sample.\n# TYPE sarmap_tak_build_errors_total counter\nsarmap_tak_build_errors_total {}",
            self.build_errors.load(std::sync::atomic::Ordering::Relaxed)
        );
    }
}

/// One sample of the map as CoT, keyed by uid.
#[derive(Debug, Default)]
struct Sample {
    events: BTreeMap<String, Item>,
}

#[derive(Debug)]
struct Item {
    cot_type: &'static str,
    xml: Arc<str>,
    content: String,
}

/// Starts the generator and one task per output; nothing when no output is configured.
pub(crate) fn spawn(
    shared: Arc<Shared>,
    shutdown: watch::Receiver<bool>,
) -> Result<Vec<JoinHandle<()>>, crate::ServerError> {
    let cfg = shared.cfg.tak.clone();
    if cfg.outputs.is_empty() {
        return Ok(vec![]);
    }
    let Some(origin) = shared.cfg.origin else {
        // `check` refuses this; kept as an error rather than a panic.
        return Err(crate::ServerError::Tak(
            "the TAK feed needs the mission's `origin`".into(),
        ));
    };
    // TLS material is read at start: a missing key is a start error, not a silent retry loop.
    let mut connectors = Vec::new();
    for o in &cfg.outputs {
        connectors.push(match o {
            TakOutput::Tls { ca, cert, key, .. } => Some(
                tls_connector(ca, cert.as_deref(), key.as_deref())
                    .map_err(|e| crate::ServerError::Tak(format!("{}: {e}", o.label())))?,
            ),
            _ => None,
        });
    }
    let (tx, rx) = watch::channel(Arc::new(Sample::default()));
    let mut tasks = Vec::new();
    let sh = shared.clone();
    let mut stop = shutdown.clone();
    let interval = Duration::from_millis(cfg.interval_ms);
    let opts = CotOptions {
        stale_after_s: cfg.stale_after_s,
        confirmed_stale_after_s: cfg.confirmed_stale_after_s,
        include_robots: cfg.include_robots,
    };
    tasks.push(tokio::spawn(async move {
        let frame = crate::geojson::enu_frame(origin);
        let mut tick = tokio::time::interval(interval);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut logged = false;
        loop {
            tokio::select! {
                _ = tick.tick() => {}
                _ = crate::stopped(&mut stop) => break,
            }
            let v = sh.victims_snapshot();
            let r = sh.robots_snapshot();
            // A cleared victim is not shown: leaving the sample makes every output delete it.
            let mut shown = v;
            shown
                .victims
                .retain(|x| x.status != VictimStatus::FalseAlarm);
            let mut view = MapView::new(&shown).with_origin(&frame);
            if opts.include_robots {
                view = view.with_robots(&r);
            }
            match sarmap_export::cot_event_list(&view, sarmap_bus::now_ns(), &opts) {
                Ok(list) => {
                    let events = list
                        .into_iter()
                        .map(|e: CotEvent| {
                            let content = e.content();
                            (
                                e.uid,
                                Item {
                                    cot_type: e.cot_type,
                                    xml: e.xml.into(),
                                    content,
                                },
                            )
                        })
                        .collect();
                    let _ = tx.send(Arc::new(Sample { events }));
                }
                Err(e) => {
                    sh.tak
                        .build_errors
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if !logged {
                        logged = true;
                        tracing::warn!(
                            "TAK feed: map sample not sent ({e}); keeping the previous one"
                        );
                    }
                }
            }
        }
    }));
    for (o, tls) in cfg.outputs.iter().cloned().zip(connectors) {
        tasks.push(tokio::spawn(output(
            shared.clone(),
            o,
            tls,
            rx.clone(),
            shutdown.clone(),
            Duration::from_secs_f64(cfg.refresh_s),
            Duration::from_secs_f64(cfg.max_backoff_s),
        )));
    }
    Ok(tasks)
}

fn tls_connector(
    ca: &Path,
    cert: Option<&Path>,
    key: Option<&Path>,
) -> Result<tokio_rustls::TlsConnector, String> {
    use std::io::BufReader;
    let open = |p: &Path| {
        std::fs::File::open(p)
            .map(BufReader::new)
            .map_err(|e| format!("opening {}: {e}", p.display()))
    };
    let certs = |p: &Path| -> Result<Vec<_>, String> {
        let list = rustls_pemfile::certs(&mut open(p)?)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| format!("reading certificates from {}: {e}", p.display()))?;
        if list.is_empty() {
            return Err(format!("{} holds no PEM certificate", p.display()));
        }
        Ok(list)
    };
    let mut roots = rustls::RootCertStore::empty();
    for c in certs(ca)? {
        roots
            .add(c)
            .map_err(|e| format!("CA certificate in {}: {e}", ca.display()))?;
    }
    // The provider is named here rather than taken from a process-wide default, which another
    // crate in the process (Zenoh's TLS) may or may not have installed. ring is the provider the
    // workspace already builds (aws-lc-rs needs cmake and minutes more); rustls deprecates it
    // for lacking post-quantum key exchange, which TAK servers do not offer either.
    #[allow(deprecated)]
    let builder = rustls::ClientConfig::builder_with_provider(Arc::new(
        rustls::crypto::ring::default_provider(),
    ))
    .with_safe_default_protocol_versions()
    .map_err(|e| format!("TLS versions: {e}"))?
    .with_root_certificates(roots);
    let config = match (cert, key) {
        (Some(c), Some(k)) => {
            let chain = certs(c)?;
            let key = rustls_pemfile::private_key(&mut open(k)?)
                .map_err(|e| format!("reading key {}: {e}", k.display()))?
                .ok_or_else(|| format!("{} holds no PEM private key", k.display()))?;
            builder
                .with_client_auth_cert(chain, key)
                .map_err(|e| format!("client certificate {}: {e}", c.display()))?
        }
        _ => builder.with_no_client_auth(),
    };
    Ok(tokio_rustls::TlsConnector::from(Arc::new(config)))
}

/// A connected stream, or a UDP socket.
enum Link {
    Stream(Box<dyn AsyncWrite + Send + Unpin>),
    Udp(tokio::net::UdpSocket, SocketAddr),
}

impl Link {
    async fn send(&mut self, doc: &str) -> std::io::Result<()> {
        match self {
            // TAK Server's streaming input takes documents back to back; the newline is for
            // humans reading a capture.
            Link::Stream(w) => {
                w.write_all(doc.as_bytes()).await?;
                w.write_all(b"\n").await
            }
            Link::Udp(s, to) => s.send_to(doc.as_bytes(), *to).await.map(|_| ()),
        }
    }

    async fn flush(&mut self) -> std::io::Result<()> {
        match self {
            Link::Stream(w) => w.flush().await,
            Link::Udp(..) => Ok(()),
        }
    }
}

async fn resolve(address: &str) -> Result<SocketAddr, (&'static str, String)> {
    tokio::net::lookup_host(address)
        .await
        .map_err(|e| ("resolve", format!("resolving {address}: {e}")))?
        .next()
        .ok_or_else(|| ("resolve", format!("{address} resolves to no address")))
}

async fn connect(
    o: &TakOutput,
    tls: Option<&tokio_rustls::TlsConnector>,
) -> Result<Link, (&'static str, String)> {
    let to = resolve(o.address()).await?;
    match o {
        TakOutput::Tcp { .. } | TakOutput::Tls { .. } => {
            let tcp =
                tokio::time::timeout(Duration::from_secs(10), tokio::net::TcpStream::connect(to))
                    .await
                    .map_err(|_| {
                        (
                            "connect",
                            format!("connecting to {to}: timed out after 10 s"),
                        )
                    })?
                    .map_err(|e| ("connect", format!("connecting to {to}: {e}")))?;
            let _ = tcp.set_nodelay(true);
            match (o, tls) {
                (
                    TakOutput::Tls {
                        address,
                        server_name,
                        ..
                    },
                    Some(c),
                ) => {
                    let host = server_name.clone().unwrap_or_else(|| {
                        address
                            .rsplit_once(':')
                            .map_or(address.as_str(), |(h, _)| h)
                            .trim_matches(['[', ']'])
                            .to_owned()
                    });
                    let name = rustls::pki_types::ServerName::try_from(host.clone())
                        .map_err(|e| ("tls", format!("server name {host}: {e}")))?;
                    let s = tokio::time::timeout(Duration::from_secs(10), c.connect(name, tcp))
                        .await
                        .map_err(|_| {
                            (
                                "tls",
                                format!("TLS handshake with {to}: timed out after 10 s"),
                            )
                        })?
                        .map_err(|e| ("tls", format!("TLS handshake with {to}: {e}")))?;
                    Ok(Link::Stream(Box::new(s)))
                }
                _ => Ok(Link::Stream(Box::new(tcp))),
            }
        }
        TakOutput::Udp { ttl, .. } => {
            let bind: SocketAddr = if to.is_ipv6() {
                "[::]:0".parse()
            } else {
                "0.0.0.0:0".parse()
            }
            .map_err(|e| ("socket", format!("{e}")))?;
            let s = tokio::net::UdpSocket::bind(bind)
                .await
                .map_err(|e| ("socket", format!("binding a UDP socket: {e}")))?;
            if let SocketAddr::V4(a) = to
                && a.ip().is_multicast()
            {
                s.set_multicast_ttl_v4(*ttl)
                    .map_err(|e| ("socket", format!("multicast TTL {ttl}: {e}")))?;
            }
            Ok(Link::Udp(s, to))
        }
    }
}

/// One output: connect, send what the sample changed, reconnect with backoff on failure.
async fn output(
    shared: Arc<Shared>,
    o: TakOutput,
    tls: Option<tokio_rustls::TlsConnector>,
    mut rx: watch::Receiver<Arc<Sample>>,
    mut stop: watch::Receiver<bool>,
    refresh: Duration,
    max_backoff: Duration,
) {
    let label = o.label();
    let stats = &shared.tak;
    stats.with(&label, |_| {});
    let mut backoff = Duration::from_secs(1);
    // Logged once per outage, not per retry; the next success says it is back.
    let mut failing = false;
    loop {
        let mut link = tokio::select! {
            r = connect(&o, tls.as_ref()) => match r {
                Ok(l) => l,
                Err((why, msg)) => {
                    stats.with(&label, |s| *s.errors.entry(why).or_default() += 1);
                    if !failing {
                        failing = true;
                        tracing::warn!(output = %label, "TAK feed: {msg}; retrying with backoff up to {} s", max_backoff.as_secs());
                    }
                    tokio::select! {
                        _ = tokio::time::sleep(backoff) => {}
                        _ = crate::stopped(&mut stop) => return,
                    }
                    backoff = (backoff * 2).min(max_backoff);
                    continue;
                }
            },
            _ = crate::stopped(&mut stop) => return,
        };
        stats.with(&label, |s| {
            s.connected = true;
            s.connects += 1;
        });
        tracing::info!(output = %label, "TAK feed connected");
        backoff = Duration::from_secs(1);
        // uid -> (type, content) as sent on this connection.
        let mut sent: BTreeMap<String, (&'static str, String)> = BTreeMap::new();
        let mut last_refresh = tokio::time::Instant::now();
        let result: Result<(), std::io::Error> = async {
            loop {
                let sample = rx.borrow_and_update().clone();
                let full = last_refresh.elapsed() >= refresh;
                if full {
                    last_refresh = tokio::time::Instant::now();
                }
                let (mut events, mut deletes) = (0u64, 0u64);
                for (uid, it) in &sample.events {
                    if full || sent.get(uid).is_none_or(|(_, c)| *c != it.content) {
                        link.send(&it.xml).await?;
                        sent.insert(uid.clone(), (it.cot_type, it.content.clone()));
                        events += 1;
                    }
                }
                let gone: Vec<String> = sent
                    .keys()
                    .filter(|u| !sample.events.contains_key(*u))
                    .cloned()
                    .collect();
                for uid in gone {
                    if let Some((ty, _)) = sent.remove(&uid) {
                        link.send(&sarmap_export::cot_delete(&uid, ty, sarmap_bus::now_ns()))
                            .await?;
                        deletes += 1;
                    }
                }
                link.flush().await?;
                if events + deletes > 0 {
                    stats.with(&label, |s| {
                        s.events += events + deletes;
                        s.deletes += deletes;
                    });
                }
                let until_refresh = refresh.saturating_sub(last_refresh.elapsed());
                tokio::select! {
                    r = rx.changed() => if r.is_err() { return Ok(()) },
                    _ = tokio::time::sleep(until_refresh) => {}
                    _ = crate::stopped(&mut stop) => return Ok(()),
                }
            }
        }
        .await;
        stats.with(&label, |s| s.connected = false);
        match result {
            Ok(()) => return,
            Err(e) => {
                stats.with(&label, |s| *s.errors.entry("write").or_default() += 1);
                tracing::warn!(output = %label, "TAK feed: connection lost ({e}); reconnecting");
                failing = true;
            }
        }
        tokio::select! {
            _ = tokio::time::sleep(backoff) => {}
            _ = crate::stopped(&mut stop) => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(outputs: Vec<TakOutput>) -> TakConfig {
        TakConfig {
            outputs,
            ..TakConfig::default()
        }
    }

    #[test]
    fn outputs_need_an_origin_and_sound_values() {
        let tcp = TakOutput::Tcp {
            address: "127.0.0.1:8087".into(),
        };
        assert!(cfg(vec![]).check(false).is_ok(), "no feed needs nothing");
        let e = cfg(vec![tcp.clone()]).check(false).unwrap_err().to_string();
        assert!(e.contains("origin"), "{e}");
        assert!(cfg(vec![tcp.clone()]).check(true).is_ok());
        let e = cfg(vec![TakOutput::Tcp {
            address: "takserver".into(),
        }])
        .check(true)
        .unwrap_err()
        .to_string();
        assert!(e.contains("host:port"), "{e}");
        let e = cfg(vec![TakOutput::Tls {
            address: "h:8089".into(),
            ca: "ca.pem".into(),
            cert: Some("c.pem".into()),
            key: None,
            server_name: None,
        }])
        .check(true)
        .unwrap_err()
        .to_string();
        assert!(e.contains("`cert` and `key`"), "{e}");
        let e = cfg(vec![TakOutput::Udp {
            address: "239.2.3.1:6969".into(),
            ttl: 0,
        }])
        .check(true)
        .unwrap_err()
        .to_string();
        assert!(e.contains("ttl"), "{e}");
        let mut c = cfg(vec![tcp]);
        c.refresh_s = f64::NAN;
        assert!(c.check(true).unwrap_err().to_string().contains("refresh_s"));
    }

    #[test]
    fn outputs_parse_from_toml() {
        let c: TakConfig = toml::from_str(
            r#"
            interval_ms = 500
            [[outputs]]
            kind = "tls"
            address = "tak.example:8089"
            ca = "truststore.pem"
            cert = "me.pem"
            key = "me.key"
            [[outputs]]
            kind = "udp"
            address = "239.2.3.1:6969"
            "#,
        )
        .unwrap();
        assert_eq!(c.interval_ms, 500);
        assert_eq!(c.outputs[0].label(), "tls://tak.example:8089");
        assert_eq!(
            c.outputs[1],
            TakOutput::Udp {
                address: "239.2.3.1:6969".into(),
                ttl: 1
            }
        );
        assert!(
            toml::from_str::<TakConfig>(
                "[[outputs]]\nkind = \"tcp\"\naddress = \"a:1\"\nport = 2\n"
            )
            .is_err(),
            "unknown keys refused"
        );
    }

    #[test]
    fn unreadable_tls_material_is_a_clear_error() {
        let e = tls_connector(Path::new("/nonexistent/ca.pem"), None, None)
            .err()
            .unwrap();
        assert!(e.contains("/nonexistent/ca.pem"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("empty.pem");
        std::fs::write(&p, "not a certificate").unwrap();
        let e = tls_connector(&p, None, None).err().unwrap();
        assert!(e.contains("no PEM certificate"), "{e}");
    }
}
