//! Bounded reordering window: buffers measurements and releases them as scans in capture-time order.

use std::cmp::Ordering;
use std::collections::{BTreeMap, BTreeSet};

use crate::error::TrackingError;
use crate::types::{Measurement, SourceId};

/// f64 with a total order (times are validated finite before they get here).
#[derive(Debug, Clone, Copy, PartialEq)]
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

/// Reordering buffer with a release horizon.
///
/// `release_until(t_now)` moves the horizon to `t_now - window` (never backwards) and releases every
/// scan captured at or before it, oldest first, ties by source id. A measurement captured at or
/// before the horizon arrives too late to be processed in order and is rejected.
#[derive(Debug, Clone)]
pub struct ReorderBuffer {
    window: f64,
    capacity: usize,
    horizon: f64,
    len: usize,
    pending: BTreeMap<(TimeKey, SourceId), Vec<Measurement>>,
    // Released scans remembered for one more window, so a re-sent scan counts as a duplicate rather
    // than as late.
    released: BTreeSet<(TimeKey, SourceId)>,
}

impl ReorderBuffer {
    /// New buffer holding measurements for `window` seconds, at most `capacity` of them.
    pub fn new(window: f64, capacity: usize) -> Self {
        Self {
            window,
            capacity,
            horizon: f64::NEG_INFINITY,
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
        if m.t <= self.horizon {
            return Err(TrackingError::Late {
                source_id: m.source.0,
                t: m.t,
                horizon: self.horizon,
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
        scan.push(m);
        self.len += 1;
        Ok(())
    }

    /// Moves the horizon to `t_now - window` and releases every scan at or before it.
    pub fn release_until(&mut self, t_now: f64) -> Vec<Scan> {
        let h = t_now - self.window;
        if h > self.horizon {
            self.horizon = h;
        }
        self.release()
    }

    /// Releases everything waiting and moves the horizon to the newest capture time.
    pub fn flush(&mut self) -> Vec<Scan> {
        if let Some(((t, _), _)) = self.pending.last_key_value() {
            self.horizon = self.horizon.max(t.0);
        }
        self.release()
    }

    fn release(&mut self) -> Vec<Scan> {
        // Keys strictly after the horizon stay; the smallest such key starts at the next float.
        let keep = self
            .pending
            .split_off(&(TimeKey(self.horizon.next_up()), SourceId(String::new())));
        let out_map = std::mem::replace(&mut self.pending, keep);
        let forget_before = TimeKey(self.horizon - self.window);
        self.released = self
            .released
            .split_off(&(forget_before, SourceId(String::new())));
        let mut out = Vec::with_capacity(out_map.len());
        for ((t, source), mut measurements) in out_map {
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
            out.push(Scan {
                t: t.0,
                source,
                measurements,
            });
        }
        out
    }
}
