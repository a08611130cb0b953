//! Rate limits and bounded trails: what keeps a long mission within the viewer's memory.
//!
//! Times are i64 nanoseconds passed in by the caller (capture stamps or a monotonic receive
//! clock), so every rule here is deterministic and tested without sleeping.

use std::collections::{HashMap, VecDeque};

/// Period in ns of a rate in Hz; `None` for 0 (stream off).
fn period_ns(hz: f64) -> Option<i64> {
    (hz.is_finite() && hz > 0.0).then(|| (1e9 / hz).round().max(1.0) as i64)
}

/// Admits at most one item per period per key (robot camera, robot), on the item's own time.
#[derive(Debug, Clone)]
pub struct RateLimiter {
    period_ns: Option<i64>,
    last: HashMap<String, i64>,
    skipped: u64,
}

impl RateLimiter {
    /// At most `hz` items per second per key; `hz = 0` admits nothing.
    pub fn new(hz: f64) -> Self {
        RateLimiter {
            period_ns: period_ns(hz),
            last: HashMap::new(),
            skipped: 0,
        }
    }

    /// Whether the item of `key` at `t_ns` is logged. An item older than the last admitted one
    /// by more than a period means the stream restarted (a replay, a robot clock reset) and is
    /// admitted; a slightly older one (reordering) counts against the rate like a newer one.
    pub fn admit(&mut self, key: &str, t_ns: i64) -> bool {
        let Some(p) = self.period_ns else {
            self.skipped += 1;
            return false;
        };
        let ok = match self.last.get(key) {
            None => true,
            Some(&last) => t_ns.saturating_sub(last) >= p || last.saturating_sub(t_ns) > p,
        };
        if ok {
            self.last.insert(key.to_string(), t_ns);
        } else {
            self.skipped += 1;
        }
        ok
    }

    /// Items refused so far.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

/// Latest-wins throttle for snapshots: logs at most one per period and keeps the newest refused
/// one, handed out by [`Throttle::poll`] once the period has passed, so the final state is never
/// lost to the limit.
#[derive(Debug, Clone)]
pub struct Throttle<T> {
    period_ns: Option<i64>,
    last: Option<i64>,
    pending: Option<T>,
    superseded: u64,
}

impl<T> Throttle<T> {
    /// At most `hz` per second; `hz = 0` hands out nothing.
    pub fn new(hz: f64) -> Self {
        Throttle {
            period_ns: period_ns(hz),
            last: None,
            pending: None,
            superseded: 0,
        }
    }

    fn due(&self, now_ns: i64) -> bool {
        match (self.period_ns, self.last) {
            (None, _) => false,
            (Some(_), None) => true,
            (Some(p), Some(last)) => now_ns.saturating_sub(last) >= p || now_ns < last,
        }
    }

    /// Offers a new value at `now_ns`: returns it when it may be logged now, otherwise keeps it
    /// as the pending value (a pending older one is dropped and counted).
    pub fn offer(&mut self, now_ns: i64, value: T) -> Option<T> {
        if self.period_ns.is_none() {
            self.superseded += 1;
            return None;
        }
        if self.due(now_ns) {
            if self.pending.take().is_some() {
                self.superseded += 1;
            }
            self.last = Some(now_ns);
            return Some(value);
        }
        if self.pending.replace(value).is_some() {
            self.superseded += 1;
        }
        None
    }

    /// The pending value, if its turn has come at `now_ns`.
    pub fn poll(&mut self, now_ns: i64) -> Option<T> {
        if self.pending.is_some() && self.due(now_ns) {
            self.last = Some(now_ns);
            return self.pending.take();
        }
        None
    }

    /// The pending value regardless of the rate (at shutdown: the recording ends current).
    pub fn take_pending(&mut self) -> Option<T> {
        self.pending.take()
    }

    /// Values dropped without ever being logged.
    pub fn superseded(&self) -> u64 {
        self.superseded
    }
}

/// A polyline of at most `cap` points that grows only when the position moved `min_step` metres.
#[derive(Debug, Clone)]
pub struct Trail {
    cap: usize,
    min_step: f64,
    points: VecDeque<[f64; 3]>,
}

impl Trail {
    /// An empty trail.
    pub fn new(cap: usize, min_step: f64) -> Self {
        Trail {
            cap,
            min_step,
            points: VecDeque::new(),
        }
    }

    /// Adds `p` if it is finite and far enough from the last point; returns whether it was added
    /// (only then does the trail need logging again).
    pub fn push(&mut self, p: [f64; 3]) -> bool {
        if self.cap == 0 || !p.iter().all(|v| v.is_finite()) {
            return false;
        }
        if let Some(last) = self.points.back() {
            let d =
                ((p[0] - last[0]).powi(2) + (p[1] - last[1]).powi(2) + (p[2] - last[2]).powi(2))
                    .sqrt();
            if d < self.min_step || (d == 0.0 && self.min_step == 0.0) {
                return false;
            }
        }
        if self.points.len() == self.cap {
            self.points.pop_front();
        }
        self.points.push_back(p);
        true
    }

    /// The points, oldest first, as f32 for Rerun.
    pub fn points_f32(&self) -> Vec<[f32; 3]> {
        self.points
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect()
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the trail has no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use proptest::prelude::*;

    const MS: i64 = 1_000_000;

    #[test]
    fn limiter_admits_one_per_period_per_key() {
        let mut l = RateLimiter::new(5.0); // 200 ms
        // A 30 fps camera for one second: frames at 0, 33, 66, … ms.
        let admitted: Vec<i64> = (0..30)
            .map(|i| i * 33 * MS)
            .filter(|&t| l.admit("ugv/front", t))
            .collect();
        assert_eq!(admitted, vec![0, 231 * MS, 462 * MS, 693 * MS, 924 * MS]);
        assert_eq!(l.skipped(), 25);
        // Another camera has its own budget.
        assert!(l.admit("drone/down", 10 * MS));
    }

    #[test]
    fn limiter_treats_a_big_jump_back_as_a_restart() {
        let mut l = RateLimiter::new(5.0);
        assert!(l.admit("a", 10_000 * MS));
        assert!(
            !l.admit("a", 9_950 * MS),
            "small reordering is rate-limited"
        );
        assert!(
            l.admit("a", 1_000 * MS),
            "a replay from the start is logged"
        );
        assert!(!l.admit("a", 1_100 * MS));
    }

    #[test]
    fn zero_rate_turns_the_stream_off() {
        let mut l = RateLimiter::new(0.0);
        assert!(!l.admit("a", 0));
        assert_eq!(l.skipped(), 1);
        let mut t = Throttle::new(0.0);
        assert_eq!(t.offer(0, 1), None);
        assert_eq!(t.poll(i64::MAX), None);
        assert_eq!(t.take_pending(), None);
    }

    #[test]
    fn throttle_keeps_the_latest_and_hands_it_out_when_due() {
        let mut t = Throttle::new(2.0); // 500 ms
        assert_eq!(t.offer(0, "a"), Some("a"));
        assert_eq!(t.offer(100 * MS, "b"), None);
        assert_eq!(t.offer(200 * MS, "c"), None);
        assert_eq!(t.superseded(), 1, "b was replaced by c before its turn");
        assert_eq!(t.poll(400 * MS), None);
        assert_eq!(t.poll(500 * MS), Some("c"));
        assert_eq!(t.poll(2_000 * MS), None, "nothing pending");
        assert_eq!(t.offer(2_000 * MS, "d"), Some("d"));
        assert_eq!(t.offer(2_100 * MS, "e"), None);
        assert_eq!(
            t.take_pending(),
            Some("e"),
            "shutdown flushes the last state"
        );
    }

    #[test]
    fn trail_is_capped_and_ignores_small_moves() {
        let mut tr = Trail::new(3, 0.5);
        assert!(tr.push([0.0, 0.0, 0.0]));
        assert!(!tr.push([0.1, 0.0, 0.0]), "still");
        assert!(!tr.push([f64::NAN, 0.0, 0.0]));
        for x in 1..=4 {
            assert!(tr.push([x as f64, 0.0, 0.0]));
        }
        assert_eq!(tr.len(), 3);
        assert_eq!(
            tr.points_f32(),
            vec![[2.0, 0.0, 0.0], [3.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
        );
        let mut off = Trail::new(0, 0.0);
        assert!(!off.push([0.0; 3]));
        assert!(off.is_empty());
    }

    proptest! {
        #[test]
        fn limiter_never_exceeds_its_rate(
            hz in 0.5f64..50.0, mut times in proptest::collection::vec(0i64..10_000_000_000, 1..300)
        ) {
            times.sort();
            let mut l = RateLimiter::new(hz);
            let admitted: Vec<i64> = times.iter().copied().filter(|&t| l.admit("k", t)).collect();
            let period = (1e9 / hz).round() as i64;
            for w in admitted.windows(2) {
                prop_assert!(w[1] - w[0] >= period);
            }
            prop_assert_eq!(admitted.len() as u64 + l.skipped(), times.len() as u64);
            prop_assert_eq!(admitted[0], times[0]);
        }
    }
}
