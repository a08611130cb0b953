//! The server's ingest queue: one bounded lane per robot and topic, served round-robin, so a
//! flood from one robot (or a load above what the pipeline can take) sheds that robot's oldest
//! frames instead of everyone's newest.
//!
//! Shedding rules, each counted under its reason through the [`ShedHook`]:
//! - `lane_full`: a lane holds `lane_capacity` samples; the lane's oldest makes room.
//! - `queue_full`: all lanes together hold `capacity` samples; the oldest of the longest lane
//!   makes room (the robot sending most pays).
//! - `superseded`: a detection frame waited longer than `max_wait` and a newer frame of the same
//!   lane waits behind it: under overload the newer one is worth more to the map than working
//!   through a backlog. A lone frame is never shed for age, nor are poses, cameras or markers.
//!
//! Within a lane the order of arrival is kept (fusion's duplicate and restart rules rely on a
//! robot's order); across lanes a batch takes one sample per lane per round.

use crate::{QueueStats, RawSample, now_ns};
use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use tokio::sync::Notify;

/// Called with (robot id as claimed by the key, reason) for every shed sample. Runs inside
/// Zenoh's callback or the consumer's batch; it must not block.
pub type ShedHook = Arc<dyn Fn(&str, &'static str) + Send + Sync>;

/// Bounds of a [`FairQueue`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FairLimits {
    /// Samples queued over all lanes.
    pub capacity: usize,
    /// Samples queued per lane (one robot, one topic).
    pub lane_capacity: usize,
    /// Longest a detection frame waits while a newer one of its lane is queued, ns.
    pub max_wait_ns: i64,
}

/// (robot, topic) as the key claims them: `sarmap/@v1/<mission>/<robot>/<topic>/…`.
type LaneKey = (String, String);

fn lane_of(key: &str) -> LaneKey {
    let mut parts = key.split('/').skip(3);
    let robot = parts.next().unwrap_or("").to_string();
    let topic = parts.next().unwrap_or("").to_string();
    (robot, topic)
}

#[derive(Default)]
struct State {
    lanes: BTreeMap<LaneKey, VecDeque<RawSample>>,
    len: usize,
    // Round-robin position: the next batch starts at the first lane after this one.
    last_served: Option<LaneKey>,
    closed: bool,
}

/// A fair, bounded, never-blocking multi-producer queue (see the module documentation).
pub struct FairQueue {
    limits: FairLimits,
    state: Mutex<State>,
    ready: Notify,
    stats: Arc<QueueStats>,
    on_shed: ShedHook,
}

impl FairQueue {
    /// An empty queue; `stats.dropped` counts every shed sample, `on_shed` says whose and why.
    pub fn new(limits: FairLimits, stats: Arc<QueueStats>, on_shed: ShedHook) -> Self {
        FairQueue {
            limits: FairLimits {
                capacity: limits.capacity.max(1),
                lane_capacity: limits.lane_capacity.max(1),
                max_wait_ns: limits.max_wait_ns.max(0),
            },
            state: Mutex::new(State::default()),
            ready: Notify::new(),
            stats,
            on_shed,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn shed(&self, robot: &str, reason: &'static str) {
        self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        (self.on_shed)(robot, reason);
    }

    /// Queues one sample, shedding the oldest of its own lane or of the longest lane when full.
    pub fn push(&self, s: RawSample) {
        self.stats.received.fetch_add(1, Ordering::Relaxed);
        let key = lane_of(&s.key);
        let mut shed: Option<(String, &'static str)> = None;
        {
            let mut st = self.lock();
            if st.closed {
                return;
            }
            let own = st.lanes.get(&key).map_or(0, VecDeque::len);
            let victim = if own >= self.limits.lane_capacity {
                Some((key.clone(), "lane_full"))
            } else if st.len >= self.limits.capacity {
                // The longest lane pays; ties go to the first in key order (deterministic).
                st.lanes
                    .iter()
                    .max_by(|a, b| a.1.len().cmp(&b.1.len()).then(b.0.cmp(a.0)))
                    .map(|(k, _)| (k.clone(), "queue_full"))
            } else {
                None
            };
            if let Some((k, reason)) = victim
                && let Some(lane) = st.lanes.get_mut(&k)
                && lane.pop_front().is_some()
            {
                if lane.is_empty() {
                    st.lanes.remove(&k);
                }
                st.len -= 1;
                shed = Some((k.0, reason));
            }
            st.len += 1;
            st.lanes.entry(key).or_default().push_back(s);
        }
        if let Some((robot, reason)) = shed {
            self.shed(&robot, reason);
        }
        self.ready.notify_one();
    }

    /// Samples queued now.
    pub fn len(&self) -> usize {
        self.lock().len
    }

    /// Whether nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Takes up to `max` samples without waiting: one per lane per round, starting after the
    /// lane the previous batch ended on, each lane oldest first (superseded frames shed).
    pub fn try_batch(&self, max: usize) -> Vec<RawSample> {
        let now = now_ns();
        let mut out = Vec::new();
        let mut shed: Vec<String> = Vec::new();
        {
            let mut st = self.lock();
            let st = &mut *st;
            while out.len() < max && st.len > 0 {
                let keys: Vec<LaneKey> = match &st.last_served {
                    Some(last) => st
                        .lanes
                        .range::<LaneKey, _>((
                            std::ops::Bound::Excluded(last.clone()),
                            std::ops::Bound::Unbounded,
                        ))
                        .chain(st.lanes.range::<LaneKey, _>(..=last.clone()))
                        .map(|(k, _)| k.clone())
                        .collect(),
                    None => st.lanes.keys().cloned().collect(),
                };
                for k in keys {
                    if out.len() >= max {
                        break;
                    }
                    let Some(lane) = st.lanes.get_mut(&k) else {
                        continue;
                    };
                    while lane.len() > 1
                        && k.1 == "detections"
                        && lane
                            .front()
                            .is_some_and(|s| now - s.recv_ns > self.limits.max_wait_ns)
                    {
                        lane.pop_front();
                        st.len -= 1;
                        shed.push(k.0.clone());
                    }
                    if let Some(s) = lane.pop_front() {
                        st.len -= 1;
                        out.push(s);
                        st.last_served = Some(k.clone());
                    }
                }
                st.lanes.retain(|_, l| !l.is_empty());
            }
        }
        for robot in shed {
            self.shed(&robot, "superseded");
        }
        out
    }

    /// Waits until something is queued, then takes a batch as [`FairQueue::try_batch`]; `None`
    /// once the queue is closed.
    pub async fn batch(&self, max: usize) -> Option<Vec<RawSample>> {
        loop {
            let notified = self.ready.notified();
            if self.lock().closed {
                return None;
            }
            let b = self.try_batch(max);
            if !b.is_empty() {
                return Some(b);
            }
            notified.await;
        }
    }

    /// Refuses further samples and wakes the consumer.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_waiters();
        self.ready.notify_one();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(robot: &str, topic: &str, n: i64, recv_ns: i64) -> RawSample {
        RawSample {
            key: format!("sarmap/@v1/m/{robot}/{topic}/cam"),
            payload: n.to_le_bytes().to_vec(),
            encoding: None,
            recv_ns,
        }
    }

    fn queue(capacity: usize, lane: usize, wait_ms: i64) -> (FairQueue, Arc<Mutex<Vec<String>>>) {
        let log = Arc::new(Mutex::new(Vec::new()));
        let l = log.clone();
        let q = FairQueue::new(
            FairLimits {
                capacity,
                lane_capacity: lane,
                max_wait_ns: wait_ms * 1_000_000,
            },
            Arc::new(QueueStats::default()),
            Arc::new(move |r: &str, why: &'static str| {
                l.lock().unwrap().push(format!("{r}:{why}"));
            }),
        );
        (q, log)
    }

    fn n(s: &RawSample) -> i64 {
        i64::from_le_bytes(s.payload[..8].try_into().unwrap())
    }

    #[test]
    fn a_flooding_robot_sheds_its_own_oldest_and_the_other_keeps_its_frames() {
        let (q, log) = queue(1000, 4, 1_000_000);
        let now = now_ns();
        for i in 0..100 {
            q.push(sample("flood", "detections", i, now));
        }
        q.push(sample("quiet", "detections", 0, now));
        let b = q.try_batch(3);
        // One per lane per round, in key order: flood's oldest kept, then quiet's only frame.
        let got: Vec<(String, i64)> = b.iter().map(|s| (lane_of(&s.key).0, n(s))).collect();
        assert_eq!(
            got,
            vec![
                ("flood".into(), 96),
                ("quiet".into(), 0),
                ("flood".into(), 97)
            ]
        );
        let shed = log.lock().unwrap();
        assert_eq!(shed.len(), 96);
        assert!(shed.iter().all(|s| s == "flood:lane_full"), "{shed:?}");
        assert_eq!(q.len(), 2);
    }

    #[test]
    fn the_total_bound_takes_from_the_longest_lane() {
        let (q, log) = queue(6, 100, 1_000_000);
        let now = now_ns();
        for i in 0..5 {
            q.push(sample("a", "detections", i, now));
        }
        q.push(sample("b", "pose", 0, now));
        q.push(sample("b", "pose", 1, now));
        assert_eq!(q.len(), 6);
        assert_eq!(*log.lock().unwrap(), vec!["a:queue_full".to_string()]);
        let all = q.try_batch(100);
        assert_eq!(all.len(), 6);
        let b: Vec<i64> = all
            .iter()
            .filter(|s| lane_of(&s.key).0 == "b")
            .map(n)
            .collect();
        assert_eq!(b, vec![0, 1], "b lost nothing");
    }

    #[test]
    fn old_detection_frames_give_way_to_newer_ones_but_a_lone_one_is_kept() {
        let (q, log) = queue(1000, 100, 50);
        let now = now_ns();
        let old = now - 200_000_000;
        q.push(sample("a", "detections", 0, old));
        q.push(sample("a", "detections", 1, old));
        q.push(sample("a", "detections", 2, now));
        q.push(sample("a", "pose", 0, old));
        q.push(sample("a", "pose", 1, old));
        q.push(sample("b", "detections", 0, old));
        let b = q.try_batch(100);
        let got: Vec<(String, String, i64)> = b
            .iter()
            .map(|s| {
                let (r, t) = lane_of(&s.key);
                (r, t, n(s))
            })
            .collect();
        assert_eq!(
            got,
            vec![
                ("a".into(), "detections".into(), 2),
                ("a".into(), "pose".into(), 0),
                ("b".into(), "detections".into(), 0),
                ("a".into(), "pose".into(), 1),
            ],
            "poses are never superseded, b's lone old frame is kept"
        );
        assert_eq!(
            *log.lock().unwrap(),
            vec!["a:superseded".to_string(), "a:superseded".to_string()]
        );
        assert!(q.is_empty());
    }

    #[test]
    fn batches_rotate_over_the_lanes() {
        let (q, _) = queue(1000, 100, 1_000_000);
        let now = now_ns();
        for r in ["a", "b", "c"] {
            for i in 0..3 {
                q.push(sample(r, "detections", i, now));
            }
        }
        let first: Vec<String> = q.try_batch(2).iter().map(|s| lane_of(&s.key).0).collect();
        let second: Vec<String> = q.try_batch(2).iter().map(|s| lane_of(&s.key).0).collect();
        assert_eq!(first, vec!["a", "b"]);
        assert_eq!(second, vec!["c", "a"], "the next batch starts after b");
    }

    #[tokio::test]
    async fn batch_waits_for_a_push_and_ends_when_closed() {
        let (q, _) = queue(10, 10, 1000);
        let q = Arc::new(q);
        let q2 = q.clone();
        let t = tokio::spawn(async move { q2.batch(10).await });
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        q.push(sample("a", "pose", 7, now_ns()));
        let b = t.await.unwrap().unwrap();
        assert_eq!(b.len(), 1);
        q.close();
        assert!(q.batch(10).await.is_none());
    }
}
