//! Bounded reordering window: buffers measurements and releases them as scans in capture-time order.

use std::cmp::Ordering;
use std::collections::{BTreeMap, BTreeSet, VecDeque};

use serde::{Deserialize, Serialize};

use crate::error::TrackingError;
use crate::types::{Measurement, SourceId};

/// f64 with a total order (times are validated finite before they get here).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct TimeKey(f64);

impl Eq for TimeKey {}

impl PartialOrd for TimeKey {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for TimeKey {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0)
    }
}

/// All measurements of one source at one capture time: the unit of assignment.
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    /// Capture time (s).
    pub t: f64,
    /// Source.
    pub source: SourceId,
    /// Measurements, sorted by position so that processing does not depend on arrival order.
    pub measurements: Vec<Measurement>,
}

/// What a source has delivered: its newest capture time and the most it has ever arrived out of
/// order, so its watermark (`newest - disorder`) is a time it will not deliver anything before.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct SourceClock {
    newest: f64,
    disorder: f64,
    // Where the source's recent measurements were: (capture time, [x0, x1, y0, y1]) per scan,
    // and their union (what the release test reads, once per source instead of per scan).
    coverage: VecDeque<(f64, [f64; 4])>,
    covered: Option<[f64; 4]>,
}

impl SourceClock {
    fn new() -> Self {
        Self {
            newest: f64::NEG_INFINITY,
            disorder: 0.0,
            coverage: VecDeque::new(),
            covered: None,
        }
    }

    fn union(&self) -> Option<[f64; 4]> {
        self.coverage.iter().map(|(_, b)| *b).reduce(merge)
    }

    fn watermark(&self) -> f64 {
        self.newest - self.disorder
    }
}

/// The smallest box `[x0, x1, y0, y1]` holding both.
fn merge(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0].min(b[0]),
        a[1].max(b[1]),
        a[2].min(b[2]),
        a[3].max(b[3]),
    ]
}

/// The degenerate box of one point.
fn point(x: f64, y: f64) -> [f64; 4] {
    [x, x, y, y]
}

/// Axis-aligned box `[x0, x1, y0, y1]` around some measurements (inverted, empty, for none).
pub(crate) fn bbox(ms: &[Measurement]) -> [f64; 4] {
    ms.iter().fold(
        [
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ],
        |b, m| merge(b, point(m.position.x, m.position.y)),
    )
}

/// Whether two boxes come within `margin` of each other.
fn near(a: &[f64; 4], b: &[f64; 4], margin: f64) -> bool {
    a[0] <= b[1] + margin && b[0] <= a[1] + margin && a[2] <= b[3] + margin && b[2] <= a[3] + margin
}

/// Reordering buffer with a release horizon.
///
/// `release_until(t_now)` moves the horizon (never backwards) to the later of `t_now - window`
/// and the earliest watermark of the sources heard from within `source_timeout`, and releases
/// every scan captured at or before it, oldest first, ties by source id. A source's watermark is
/// the newest frame it called complete ([`ReorderBuffer::note_source`]) less the largest
/// disorder it has shown: once every live source has completed a frame at or after a scan,
/// nothing can still arrive before it, so it need not wait out the whole window. The window
/// stays the bound for a source that lags or falls silent.
///
/// Scans after the horizon are also released early when nothing can still arrive that concerns
/// them: their own source has completed them, and every live source still behind them has had
/// no measurement within `margin` metres of them over the last `source_timeout` (robots watching
/// different parts of the site do not wait for each other), nor has an earlier scan still held.
///
/// A measurement captured at or before `t_now - window` is rejected as late. One after that but
/// at or before the release horizon (a source's first frame behind others that were not waiting
/// for it, or disorder it has not shown before) is still accepted and released with the next
/// call: the tracker applies it to tracks that may already be a little ahead of it (out of
/// sequence, counted) rather than lose it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReorderBuffer {
    window: f64,
    source_timeout: f64,
    margin: f64,
    sources: BTreeMap<SourceId, SourceClock>,
    capacity: usize,
    horizon: f64,
    late_horizon: f64,
    // Newest capture time pushed or completed, for `flush`.
    newest: f64,
    len: usize,
    pending: BTreeMap<(TimeKey, SourceId), Vec<Measurement>>,
    // Released scans remembered for one more window, so a re-sent scan counts as a duplicate rather
    // than as late.
    released: BTreeSet<(TimeKey, SourceId)>,
}

impl ReorderBuffer {
    /// New buffer holding measurements for at most `window` seconds, at most `capacity` of them,
    /// waiting for sources heard from within `source_timeout` seconds whose recent measurements
    /// came within `margin` metres.
    pub fn new(window: f64, source_timeout: f64, margin: f64, capacity: usize) -> Self {
        Self {
            window,
            source_timeout,
            margin,
            sources: BTreeMap::new(),
            capacity,
            horizon: f64::NEG_INFINITY,
            late_horizon: f64::NEG_INFINITY,
            newest: f64::NEG_INFINITY,
            len: 0,
            pending: BTreeMap::new(),
            released: BTreeSet::new(),
        }
    }

    /// Current release horizon (s); negative infinity before the first release.
    pub fn horizon(&self) -> f64 {
        self.horizon
    }

    /// Measurements waiting.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is waiting.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Buffers a validated measurement, or says why not.
    pub fn push(&mut self, m: Measurement) -> Result<(), TrackingError> {
        let key = (TimeKey(m.t), m.source.clone());
        if self.released.contains(&key) {
            return Err(TrackingError::Duplicate {
                source_id: m.source.0,
                t: m.t,
            });
        }
        if m.t <= self.late_horizon {
            return Err(TrackingError::Late {
                source_id: m.source.0,
                t: m.t,
                horizon: self.late_horizon,
            });
        }
        if self.len >= self.capacity {
            return Err(TrackingError::BufferFull {
                capacity: self.capacity,
            });
        }
        let scan = self.pending.entry(key).or_default();
        let same = |o: &Measurement| {
            o.position == m.position && o.meta == m.meta && o.class == m.class && o.score == m.score
        };
        if scan.iter().any(same) {
            return Err(TrackingError::Duplicate {
                source_id: m.source.0,
                t: m.t,
            });
        }
        let c = match self.sources.get_mut(&m.source) {
            Some(c) => c,
            None => self
                .sources
                .entry(m.source.clone())
                .or_insert_with(SourceClock::new),
        };
        // Arriving behind what the source already called complete: it delivers out of order by
        // this much, so its watermark must trail its newest frame by as much from now on.
        if m.t < c.newest {
            c.disorder = c.disorder.max(c.newest - m.t);
        }
        self.newest = self.newest.max(m.t);
        let p = point(m.position.x, m.position.y);
        match c.coverage.back_mut() {
            Some((t, b)) if *t == m.t => *b = merge(*b, p),
            _ => c.coverage.push_back((m.t, p)),
        }
        let keep_after = m.t - self.source_timeout;
        let mut expired = false;
        while c.coverage.front().is_some_and(|(t, _)| *t < keep_after) {
            c.coverage.pop_front();
            expired = true;
        }
        c.covered = match (expired, c.covered) {
            (false, Some(u)) => Some(merge(u, p)),
            _ => c.union(),
        };
        scan.push(m);
        self.len += 1;
        Ok(())
    }

    /// Records that `source` has delivered everything of its frame captured at `t` (with or
    /// without measurements for this buffer), which moves its watermark. A source that never
    /// calls this is never waited for and never releases anything early: the window alone rules.
    pub fn note_source(&mut self, source: &SourceId, t: f64) {
        if !t.is_finite() {
            return;
        }
        let c = match self.sources.get_mut(source) {
            Some(c) => c,
            None => self
                .sources
                .entry(source.clone())
                .or_insert_with(SourceClock::new),
        };
        if t < c.newest {
            c.disorder = c.disorder.max(c.newest - t);
        } else {
            c.newest = t;
        }
        self.newest = self.newest.max(t);
    }

    /// Moves the horizon (see the type's documentation), releases every scan at or before it,
    /// then the independent scans after it.
    pub fn release_until(&mut self, t_now: f64) -> Vec<Scan> {
        let live_after = t_now - self.source_timeout;
        // A source that only pushed (never completed a frame) has no watermark: it is kept for
        // its coverage while it pushes, and never waited for.
        self.sources.retain(|_, c| {
            c.newest >= live_after || c.coverage.back().is_some_and(|(t, _)| *t >= live_after)
        });
        let watermark = self
            .sources
            .values()
            .filter(|c| c.newest >= live_after)
            .map(SourceClock::watermark)
            .fold(f64::INFINITY, f64::min);
        self.late_horizon = self.late_horizon.max(t_now - self.window);
        let mut h = t_now - self.window;
        if watermark.is_finite() {
            h = h.max(watermark);
        }
        if h > self.horizon {
            self.horizon = h;
        }
        let mut out = self.release();
        out.extend(self.release_independent(live_after));
        out
    }

    /// Pending scans after the horizon that nothing still to come can concern (see the type's
    /// documentation), oldest first.
    fn release_independent(&mut self, live_after: f64) -> Vec<Scan> {
        let mut held: Vec<[f64; 4]> = Vec::new();
        let mut ready = Vec::new();
        for ((t, source), ms) in &self.pending {
            let b = bbox(ms);
            let complete = self
                .sources
                .get(source)
                .is_some_and(|c| c.watermark() >= t.0);
            let blocked = !complete
                || held.iter().any(|h| near(h, &b, self.margin))
                || self.sources.iter().any(|(other, c)| {
                    other != source
                        && c.newest >= live_after
                        && c.watermark() < t.0
                        && c.covered.is_some_and(|cb| near(&cb, &b, self.margin))
                });
            if blocked {
                held.push(b);
            } else {
                ready.push((*t, source.clone()));
            }
        }
        let mut out = Vec::with_capacity(ready.len());
        for key in ready {
            if let Some(measurements) = self.pending.remove(&key) {
                out.push(self.released_scan(key, measurements));
            }
        }
        out
    }

    /// Releases everything waiting and moves the horizon to the newest capture time.
    pub fn flush(&mut self) -> Vec<Scan> {
        self.horizon = self.horizon.max(self.newest);
        // The end of the recording: nothing before it can be processed in order any more.
        self.late_horizon = self.late_horizon.max(self.horizon);
        self.release()
    }

    fn release(&mut self) -> Vec<Scan> {
        // Keys strictly after the horizon stay; the smallest such key starts at the next float.
        let keep = self
            .pending
            .split_off(&(TimeKey(self.horizon.next_up()), SourceId(String::new())));
        let out_map = std::mem::replace(&mut self.pending, keep);
        // Kept one window past the late horizon, so a re-sent scan is told apart from a late one.
        let forget_before = TimeKey(self.late_horizon - self.window);
        self.released = self
            .released
            .split_off(&(forget_before, SourceId(String::new())));
        let mut out = Vec::with_capacity(out_map.len());
        for (key, measurements) in out_map {
            out.push(self.released_scan(key, measurements));
        }
        out
    }

    fn released_scan(
        &mut self,
        (t, source): (TimeKey, SourceId),
        mut measurements: Vec<Measurement>,
    ) -> Scan {
        self.len -= measurements.len();
        self.released.insert((t, source.clone()));
        measurements.sort_by(|a, b| {
            a.position
                .x
                .total_cmp(&b.position.x)
                .then(a.position.y.total_cmp(&b.position.y))
                .then(a.meta.cmp(&b.meta))
                .then(a.class.cmp(&b.class))
        });
        Scan {
            t: t.0,
            source,
            measurements,
        }
    }
}
