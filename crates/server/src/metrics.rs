//! Prometheus metrics, hand-written in the text exposition format.
//!
//! Hand-written rather than `prometheus-client`: the server has a dozen series, two of them
//! labelled, and the exposition format is a few lines; the histogram here also answers
//! percentile queries (p50/p99 for the load benchmark), which a Prometheus client library does
//! not.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Fine log-spaced buckets: 20 per decade from 1 µs to 100 s.
const PER_DECADE: usize = 20;
const DECADES: usize = 8;
const MIN_S: f64 = 1e-6;
const BUCKETS: usize = PER_DECADE * DECADES;

/// A latency histogram (seconds) with log-spaced buckets (about 12 % wide).
pub struct Histogram {
    counts: Vec<AtomicU64>,
    overflow: AtomicU64,
    sum_ns: AtomicU64,
    count: AtomicU64,
    max_ns: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            counts: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            overflow: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
            count: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
        }
    }
}

fn edge(i: usize) -> f64 {
    MIN_S * 10f64.powf((i + 1) as f64 / PER_DECADE as f64)
}

impl Histogram {
    /// Records one duration in nanoseconds (negative values, from clock skew, count as 0).
    pub fn observe_ns(&self, ns: i64) {
        let ns = ns.max(0) as u64;
        let s = ns as f64 * 1e-9;
        let idx = if s <= MIN_S {
            0
        } else {
            ((s / MIN_S).log10() * PER_DECADE as f64).floor() as usize
        };
        match self.counts.get(idx) {
            Some(c) => c.fetch_add(1, Ordering::Relaxed),
            None => self.overflow.fetch_add(1, Ordering::Relaxed),
        };
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.max_ns.fetch_max(ns, Ordering::Relaxed);
    }

    /// Number of observations.
    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    /// Largest observation, seconds.
    pub fn max_s(&self) -> f64 {
        self.max_ns.load(Ordering::Relaxed) as f64 * 1e-9
    }

    /// Upper edge of the bucket holding quantile `q` in [0, 1], seconds (`None` when empty).
    pub fn quantile_s(&self, q: f64) -> Option<f64> {
        let total = self.count();
        if total == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c.load(Ordering::Relaxed);
            if seen >= rank {
                return Some(edge(i).min(self.max_s().max(MIN_S)));
            }
        }
        Some(self.max_s())
    }

    fn expose(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        let mut cum = 0;
        for (i, c) in self.counts.iter().enumerate() {
            cum += c.load(Ordering::Relaxed);
            // Every fifth fine edge: four buckets per decade keeps the exposition short.
            if (i + 1) % 5 == 0 {
                let _ = writeln!(out, "{name}_bucket{{le=\"{:.6e}\"}} {cum}", edge(i));
            }
        }
        let total = self.count();
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {total}");
        let _ = writeln!(
            out,
            "{name}_sum {}\n{name}_count {total}",
            self.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9
        );
    }
}

/// Distinct robot ids outside `[[robots]]` that get series of their own in `/metrics` and lines
/// of their own in the log; beyond them every unconfigured id counts as [`OTHER_ROBOTS`], so a
/// peer sending from 10^5 made-up ids costs one series per reason, not 10^5.
pub const MAX_UNCONFIGURED_LABELS: usize = 16;

pub use sarmap_fusion::OTHER_ROBOTS;

/// Which robot ids are labelled as themselves.
#[derive(Default)]
struct RobotLabels {
    configured: std::collections::HashSet<String>,
    unconfigured: std::collections::HashSet<String>,
}

/// Every metric the server exposes at `/metrics`.
#[derive(Default)]
pub struct Metrics {
    labels: Mutex<RobotLabels>,
    accepted: Mutex<BTreeMap<(String, &'static str), u64>>,
    rejected: Mutex<BTreeMap<(String, String), u64>>,
    shed: Mutex<BTreeMap<(String, &'static str), u64>>,
    /// Samples Zenoh handed to the ingest queue.
    pub queue_received: AtomicU64,
    /// Samples shed by the ingest queue (overload), all robots and reasons.
    pub queue_dropped: AtomicU64,
    /// Detections in accepted frames.
    pub detections: AtomicU64,
    /// Crew actions recorded.
    pub crew_actions: AtomicU64,
    /// Entries replayed from the record at start.
    pub replayed: AtomicU64,
    /// Store commits that failed (the batch was not applied).
    pub store_errors: AtomicU64,
    /// Open live connections (WebSocket + SSE).
    pub live_clients: AtomicU64,
    /// Store commit time per batch.
    pub store_commit: Histogram,
    /// Receive to applied-in-the-map time per accepted message.
    pub recv_to_applied: Histogram,
    /// Capture stamp to applied-in-the-map time per accepted message (includes the network and
    /// the robot's clock offset).
    pub stamp_to_applied: Histogram,
    /// Capture stamp to visible-in-the-tracks time per scan (one robot, class and capture time):
    /// `stamp_to_applied` plus the wait in the tracker's reordering.
    pub stamp_to_visible: Histogram,
    /// Decode and validation time per batch (off the sequencer).
    pub decode: Histogram,
    /// Fusion time per batch (ingest and advance).
    pub fusion: Histogram,
    /// Batch sizes are not latencies, so they are a plain sum/count.
    pub batches: AtomicU64,
    /// Snapshots of the map written.
    pub snapshots_written: AtomicU64,
    /// Snapshots that could not be written (the record is unaffected).
    pub snapshot_errors: AtomicU64,
    /// Size of the last snapshot written, bytes.
    pub snapshot_bytes: AtomicU64,
    /// Record position of the snapshot the start continued from (0: full replay).
    pub restored_seq: AtomicU64,
    /// Time the sequencer spends copying the map for a snapshot (ingest waits for this only).
    pub snapshot_capture: Histogram,
    /// Time to encode and store one snapshot (on the writer's own thread).
    pub snapshot_write: Histogram,
    snapshots_skipped: Mutex<BTreeMap<&'static str, u64>>,
}

/// Message kinds, for counts restored from a snapshot (the live counts use `Message::kind`).
const KINDS: [&str; 6] = [
    "camera",
    "pose",
    "detections",
    "marker_drop",
    "marker_sighting",
    "marker_range",
];

pub(crate) fn esc(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

impl Metrics {
    /// The robots of `[[robots]]`: always labelled as themselves.
    pub fn set_configured<'a>(&self, ids: impl IntoIterator<Item = &'a str>) {
        if let Ok(mut l) = self.labels.lock() {
            l.configured = ids.into_iter().map(str::to_owned).collect();
        }
    }

    /// The label `robot` is counted and logged under: itself for configured robots and the
    /// first [`MAX_UNCONFIGURED_LABELS`] other ids, [`OTHER_ROBOTS`] for the rest.
    pub fn robot_label(&self, robot: &str) -> String {
        let Ok(mut l) = self.labels.lock() else {
            return OTHER_ROBOTS.to_owned();
        };
        if l.configured.contains(robot) || l.unconfigured.contains(robot) {
            return robot.to_owned();
        }
        if l.unconfigured.len() < MAX_UNCONFIGURED_LABELS {
            l.unconfigured.insert(robot.to_owned());
            return robot.to_owned();
        }
        OTHER_ROBOTS.to_owned()
    }

    /// Counts `n` accepted messages of a kind given by name (from a snapshot's counters);
    /// a kind this build does not know is left out.
    pub fn accept_n(&self, robot: &str, kind: &str, n: u64) {
        let Some(kind) = KINDS.iter().find(|k| **k == kind) else {
            return;
        };
        let robot = self.robot_label(robot);
        if let Ok(mut m) = self.accepted.lock() {
            *m.entry((robot, kind)).or_default() += n;
        }
    }

    /// Counts a snapshot passed over at start or by the timeline, by reason.
    pub fn snapshot_skipped(&self, reason: &'static str) {
        if let Ok(mut m) = self.snapshots_skipped.lock() {
            *m.entry(reason).or_default() += 1;
        }
    }

    /// Snapshots passed over for one reason.
    pub fn snapshots_skipped(&self, reason: &str) -> u64 {
        self.snapshots_skipped
            .lock()
            .ok()
            .and_then(|m| m.get(reason).copied())
            .unwrap_or(0)
    }

    /// Counts an accepted message.
    pub fn accept(&self, robot: &str, kind: &'static str) {
        let robot = self.robot_label(robot);
        if let Ok(mut m) = self.accepted.lock() {
            *m.entry((robot, kind)).or_default() += 1;
        }
    }

    /// Counts a rejected message (under [`Metrics::robot_label`]); returns the new count for
    /// that label and reason.
    pub fn reject(&self, robot: &str, reason: &str) -> u64 {
        let robot = self.robot_label(robot);
        match self.rejected.lock() {
            Ok(mut m) => {
                let c = m.entry((robot, reason.to_string())).or_default();
                *c += 1;
                *c
            }
            Err(_) => 0,
        }
    }

    /// Rejections of one robot, all reasons.
    pub fn rejected_by(&self, robot: &str) -> u64 {
        self.rejected
            .lock()
            .map(|m| {
                m.iter()
                    .filter(|((r, _), _)| r == robot)
                    .map(|(_, c)| c)
                    .sum()
            })
            .unwrap_or(0)
    }

    /// Rejections of one robot per reason.
    pub fn rejected_reasons(&self, robot: &str) -> BTreeMap<String, u64> {
        self.rejected
            .lock()
            .map(|m| {
                m.iter()
                    .filter(|((r, _), _)| r == robot)
                    .map(|((_, why), c)| (why.clone(), *c))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Total rejections of `reason` over every robot.
    pub fn rejected_total(&self, reason: &str) -> u64 {
        self.rejected
            .lock()
            .map(|m| {
                m.iter()
                    .filter(|((_, why), _)| why == reason)
                    .map(|(_, c)| c)
                    .sum()
            })
            .unwrap_or(0)
    }

    /// Counts a message shed by the ingest queue under overload; the first of each robot and
    /// reason is logged (the rest only counted: a flood must not flood the log too).
    pub fn shed(&self, robot: &str, reason: &'static str) {
        let label = self.robot_label(robot);
        let first = match self.shed.lock() {
            Ok(mut m) => {
                let c = m.entry((label.clone(), reason)).or_default();
                *c += 1;
                *c == 1
            }
            Err(_) => false,
        };
        if first {
            tracing::warn!(
                robot = %label,
                reason,
                "ingest overloaded, shedding this robot's oldest frames (first one; all counted \
                 in sarmap_messages_shed_total and /api/v1/robots)"
            );
        }
    }

    /// Messages of one robot shed by the ingest queue, per reason.
    pub fn shed_reasons(&self, robot: &str) -> BTreeMap<String, u64> {
        self.shed
            .lock()
            .map(|m| {
                m.iter()
                    .filter(|((r, _), _)| r == robot)
                    .map(|((_, why), c)| ((*why).to_owned(), *c))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Messages shed by the ingest queue, all robots and reasons.
    pub fn shed_total(&self) -> u64 {
        self.shed.lock().map(|m| m.values().sum()).unwrap_or(0)
    }

    /// Total accepted messages.
    pub fn accepted_total(&self) -> u64 {
        self.accepted.lock().map(|m| m.values().sum()).unwrap_or(0)
    }

    /// The text exposition.
    pub fn render(&self) -> String {
        let mut out = String::with_capacity(8192);
        let _ = writeln!(
            out,
            "# HELP sarmap_messages_accepted_total Robot messages accepted (durable and applied).\n# TYPE sarmap_messages_accepted_total counter"
        );
        if let Ok(m) = self.accepted.lock() {
            for ((robot, kind), c) in m.iter() {
                let _ = writeln!(
                    out,
                    "sarmap_messages_accepted_total{{robot=\"{}\",kind=\"{kind}\"}} {c}",
                    esc(robot)
                );
            }
        }
        let _ = writeln!(
            out,
            "# HELP sarmap_messages_rejected_total Robot messages rejected, by robot and reason.\n# TYPE sarmap_messages_rejected_total counter"
        );
        if let Ok(m) = self.rejected.lock() {
            for ((robot, reason), c) in m.iter() {
                let _ = writeln!(
                    out,
                    "sarmap_messages_rejected_total{{robot=\"{}\",reason=\"{}\"}} {c}",
                    esc(robot),
                    esc(reason)
                );
            }
        }
        let _ = writeln!(
            out,
            "# HELP sarmap_messages_shed_total Robot messages shed by the ingest queue under overload (never recorded), by robot and reason.\n# TYPE sarmap_messages_shed_total counter"
        );
        if let Ok(m) = self.shed.lock() {
            for ((robot, reason), c) in m.iter() {
                let _ = writeln!(
                    out,
                    "sarmap_messages_shed_total{{robot=\"{}\",reason=\"{reason}\"}} {c}",
                    esc(robot)
                );
            }
        }
        let _ = writeln!(
            out,
            "# HELP sarmap_snapshots_skipped_total Snapshots of the map passed over (at start or by the timeline), by reason.\n# TYPE sarmap_snapshots_skipped_total counter"
        );
        if let Ok(m) = self.snapshots_skipped.lock() {
            for (reason, c) in m.iter() {
                let _ = writeln!(
                    out,
                    "sarmap_snapshots_skipped_total{{reason=\"{reason}\"}} {c}"
                );
            }
        }
        let counters: [(&str, &str, &AtomicU64); 12] = [
            (
                "sarmap_snapshots_written_total",
                "Snapshots of the map written.",
                &self.snapshots_written,
            ),
            (
                "sarmap_snapshot_errors_total",
                "Snapshots that could not be written (the record is unaffected).",
                &self.snapshot_errors,
            ),
            (
                "sarmap_snapshot_bytes",
                "Size of the last snapshot written, bytes.",
                &self.snapshot_bytes,
            ),
            (
                "sarmap_restored_snapshot_seq",
                "Record position of the snapshot the start continued from (0: full replay).",
                &self.restored_seq,
            ),
            (
                "sarmap_queue_received_total",
                "Samples handed to the ingest queue by Zenoh.",
                &self.queue_received,
            ),
            (
                "sarmap_queue_dropped_total",
                "Samples shed by the ingest queue (sum of sarmap_messages_shed_total).",
                &self.queue_dropped,
            ),
            (
                "sarmap_detections_total",
                "Detections in accepted detection frames.",
                &self.detections,
            ),
            (
                "sarmap_crew_actions_total",
                "Crew actions recorded.",
                &self.crew_actions,
            ),
            (
                "sarmap_replayed_entries_total",
                "Record entries replayed at start.",
                &self.replayed,
            ),
            (
                "sarmap_store_errors_total",
                "Failed store commits (the batch was not applied).",
                &self.store_errors,
            ),
            (
                "sarmap_ingest_batches_total",
                "Batches committed and applied.",
                &self.batches,
            ),
            (
                "sarmap_live_clients",
                "Open WebSocket and SSE connections.",
                &self.live_clients,
            ),
        ];
        for (name, help, v) in counters {
            let kind = if name.ends_with("_total") {
                "counter"
            } else {
                "gauge"
            };
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {}",
                v.load(Ordering::Relaxed)
            );
        }
        self.snapshot_capture.expose(
            &mut out,
            "sarmap_snapshot_capture_seconds",
            "Time ingest waited while the map was copied for a snapshot.",
        );
        self.snapshot_write.expose(
            &mut out,
            "sarmap_snapshot_write_seconds",
            "Time to encode and store one snapshot (off the ingest path).",
        );
        self.store_commit.expose(
            &mut out,
            "sarmap_store_commit_seconds",
            "Time to commit one batch to the mission record.",
        );
        self.recv_to_applied.expose(
            &mut out,
            "sarmap_recv_to_applied_seconds",
            "Receive to applied-in-the-map time per accepted message.",
        );
        self.stamp_to_applied.expose(
            &mut out,
            "sarmap_stamp_to_applied_seconds",
            "Capture stamp to applied-in-the-map time per accepted message.",
        );
        self.stamp_to_visible.expose(
            &mut out,
            "sarmap_stamp_to_visible_seconds",
            "Capture stamp to in-the-tracks time per scan (robot, class, capture time).",
        );
        self.decode.expose(
            &mut out,
            "sarmap_decode_seconds",
            "Decode and validation time per batch.",
        );
        self.fusion.expose(
            &mut out,
            "sarmap_fusion_seconds",
            "Fusion (ingest and advance) time per batch.",
        );
        out
    }
}

/// Appends fusion's per-detection counters: detections dropped by robot and reason, and
/// detections placed by localization method.
pub fn render_fusion(out: &mut String, c: &sarmap_fusion::Counters) {
    let _ = writeln!(
        out,
        "# HELP sarmap_detections_dropped_total Detections of accepted frames not placed on the map, by robot and reason.\n# TYPE sarmap_detections_dropped_total counter"
    );
    for (robot, rc) in &c.robots {
        for (reason, n) in &rc.dropped {
            let _ = writeln!(
                out,
                "sarmap_detections_dropped_total{{robot=\"{}\",reason=\"{}\"}} {n}",
                esc(robot),
                esc(reason)
            );
        }
    }
    let _ = writeln!(
        out,
        "# HELP sarmap_detections_localized_total Detections placed on the ground, by method.\n# TYPE sarmap_detections_localized_total counter"
    );
    for (method, n) in &c.localized {
        let _ = writeln!(
            out,
            "sarmap_detections_localized_total{{method=\"{}\"}} {n}",
            esc(method)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_bracket_the_observations() {
        let h = Histogram::default();
        for ms in 1..=100 {
            h.observe_ns(ms * 1_000_000);
        }
        let p50 = h.quantile_s(0.5).unwrap_or(0.0);
        let p99 = h.quantile_s(0.99).unwrap_or(0.0);
        // Buckets are ~12 % wide: the upper edge is within that of the true value.
        assert!((0.050..0.050 * 1.13).contains(&p50), "p50 {p50}");
        assert!((0.099..0.100 * 1.13).contains(&p99), "p99 {p99}");
        assert!((h.max_s() - 0.1).abs() < 1e-12);
        assert!(Histogram::default().quantile_s(0.5).is_none());
    }

    #[test]
    fn labels_are_escaped_and_counted() {
        let m = Metrics::default();
        m.reject("r\"1", "malformed");
        m.reject("r\"1", "malformed");
        m.accept("r2", "pose");
        let text = m.render();
        assert!(
            text.contains(
                "sarmap_messages_rejected_total{robot=\"r\\\"1\",reason=\"malformed\"} 2"
            ),
            "{text}"
        );
        assert!(text.contains("sarmap_messages_accepted_total{robot=\"r2\",kind=\"pose\"} 1"));
        assert_eq!(m.rejected_by("r\"1"), 2);
    }
}
