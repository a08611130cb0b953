//! Negative information for re-identification: a lost victim whose place a robot has since
//! looked at, again and again, without detecting anyone there has left it. Its
//! re-identification radius then grows at a walking pace rather than at the slow pace of an
//! injured person who stays put, so a walker seen only while pausing is still one victim when
//! it turns up metres away. A victim whose place nobody has looked at keeps the slow radius: a
//! new person a few metres away is then more likely a neighbour than the same person.

use serde::{Deserialize, Serialize};

use super::*;

/// Looks at a lost victim's place, none with a detection there, after which it has left: with
/// detectors missing 3–10 % of visible people per frame, ten misses in a row of someone still
/// there happen about once in 10¹⁰ (occlusion aside, hence the camera height below).
pub(crate) const LEFT_AFTER_LOOKS: u32 = 10;

/// Pace assumed for a victim that has left its place and was never seen walking (m/s): a slow
/// walk. The grown radius keeps the still bound `reacquire_max_m`: an occluded person (under a
/// tarp) also looks gone, and must not be folded into a newcomer far away.
pub(crate) const LEFT_SPEED_MPS: f64 = 1.0;

/// A look counts only from a camera at least this far above the victim's place (m): a ground
/// robot's low camera loses people behind rubble, which is not evidence that they left.
const MIN_CAMERA_HEIGHT_M: f64 = 3.0;

/// Nearest a look may come to the image border, as a fraction of its size: a person at the
/// very edge is partly outside the image and often not detected.
const BORDER_FRACTION: f64 = 0.05;

/// Smallest image a 1 m tall person may have for a look to count (px): farther people are
/// detected unreliably.
const MIN_PERSON_PX: f64 = 24.0;

/// A lost victim is watched for this long after its last sighting (s); older ones keep what
/// they have.
const WATCH_S: f64 = 120.0;

/// Detections within this distance of a lost victim's place mean somebody may be there (m).
const PRESENT_RADIUS_M: f64 = 1.5;

/// How often a lost victim's place was looked at without a detection there, since its last
/// sighting.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct Absence {
    /// The victim's last sighting the count refers to (ns); a newer sighting restarts it.
    since_ns: i64,
    /// Looks without a detection there.
    looks: u32,
    /// Whether the victim's departure was already checked for a newer victim that is it.
    #[serde(default)]
    checked: bool,
}

impl Absence {
    /// True when the victim, last seen at `last_seen_ns`, has been looked for often enough
    /// without being found to have left its place.
    pub(crate) fn has_left(&self, last_seen_ns: i64) -> bool {
        self.since_ns == last_seen_ns && self.looks >= LEFT_AFTER_LOOKS
    }
}

impl Fusion {
    /// Lost victims that have just been found to have left their place: a victim born since
    /// their last sighting, within the grown radius, is most likely them (a track of the walker
    /// started before the count was complete), and takes them over, as when a victim is lost
    /// beside its successor (see `take_over`).
    pub(crate) fn fold_departed(&mut self, t: f64, out: &mut Vec<FusionEvent>) {
        let departed: Vec<u64> = self
            .recently_lost
            .iter()
            .copied()
            .filter(|v| {
                self.victims.get(v).is_some_and(|e| {
                    !e.live
                        && !e.absent.checked
                        && e.snapshot
                            .as_ref()
                            .is_some_and(|s| e.absent.has_left(s.last_seen_ns))
                })
            })
            .collect();
        for vid in departed {
            let Some(e) = self.victims.get_mut(&vid) else {
                continue;
            };
            e.absent.checked = true;
            let key = e.class_key.clone();
            let mut touched = BTreeSet::new();
            let folded = self.take_over(&key, vid);
            if folded.is_some() {
                self.recently_lost.remove(&vid);
            }
            victims::note_fold(folded, t, &mut touched, out);
            for v in touched {
                self.refresh_snapshot(v);
            }
        }
    }

    /// One detection frame of `f.robot`'s camera `cam` at body pose `body` looked at the places
    /// of the lost victims: each one in view and in range, with no detection of its class
    /// within [`PRESENT_RADIUS_M`] (`present`: class and ground position of every detection
    /// localized in the frame), counts a look without it. A frame with a detection that could
    /// not be placed says nothing (it may have been the victim).
    pub(crate) fn note_absences(
        &mut self,
        f: &DetectionFrame,
        cam: &CameraEntry,
        body: Option<&(Isometry3<f64>, Option<[f64; 36]>)>,
        present: &[(String, [f64; 2])],
        unplaced: bool,
    ) {
        if self.recently_lost.is_empty() || unplaced {
            return;
        }
        let Some(c2w) = cam.world_pose(body.map(|(p, _)| p)) else {
            return;
        };
        let w2c = c2w.inverse();
        let (w, h) = (f64::from(cam.width), f64::from(cam.height));
        let fx = cam.model.intrinsics.fx;
        let watch_ns = (WATCH_S * 1e9) as i64;
        let mut done = Vec::new();
        for &vid in &self.recently_lost {
            let Some(e) = self.victims.get_mut(&vid) else {
                done.push(vid);
                continue;
            };
            let Some(s) = e.snapshot.as_ref().filter(|_| !e.live) else {
                done.push(vid);
                continue;
            };
            if f.stamp_ns.saturating_sub(s.last_seen_ns) > watch_ns {
                done.push(vid);
                continue;
            }
            // Only a robot that has detected this victim is known to detect its class.
            if f.stamp_ns <= s.last_seen_ns || !s.seen_by.contains(&f.robot) {
                continue;
            }
            let p = s.position_enu;
            if c2w.translation.z - p[2] < MIN_CAMERA_HEIGHT_M {
                continue;
            }
            if present.iter().any(|(class, q)| {
                *class == e.class_key && (q[0] - p[0]).hypot(q[1] - p[1]) <= PRESENT_RADIUS_M
            }) {
                continue;
            }
            // The middle of a standing person's body; a lying one's is lower, and the margin
            // covers the difference.
            let mid = w2c * Point3::new(p[0], p[1], p[2] + 0.5);
            if mid.z <= 0.0 || fx / mid.z < MIN_PERSON_PX {
                continue;
            }
            let Some(px) = cam.model.project(&mid) else {
                continue;
            };
            let (mx, my) = (BORDER_FRACTION * w, BORDER_FRACTION * h);
            if px.x < mx || px.x > w - mx || px.y < my || px.y > h - my {
                continue;
            }
            if e.absent.since_ns != s.last_seen_ns {
                e.absent = Absence {
                    since_ns: s.last_seen_ns,
                    looks: 0,
                    checked: false,
                };
            }
            e.absent.looks = e.absent.looks.saturating_add(1);
        }
        for vid in done {
            self.recently_lost.remove(&vid);
        }
    }
}
