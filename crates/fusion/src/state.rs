//! The pipeline's state apart from its configuration, for snapshots of the fused map.
//!
//! What [`Fusion::new`] derives from the configuration (ENU frame, class table, keypoint
//! completer) is not part of it: a state is only meaningful together with the configuration it
//! was taken under, and the caller (the server) refuses a state whose configuration differs.
//! Everything else that a later message or tick can read is: the victims with their crew
//! records, the trackers (reordering buffers included), the robots' poses, cameras and frame
//! windows, the terrain grid, the counters and the id and sequence counters. That is what makes
//! `restore(state())` continue exactly as the original pipeline would (tested below).

use std::collections::{BTreeMap, VecDeque};

use sarmap_terrain::ElevationGrid;
use sarmap_tracking::{TrackId, Tracker};
use serde::{Deserialize, Serialize};

use crate::{Counters, Fusion, FusionConfig, FusionError, Localized, RobotEntry, VictimEntry};

/// Everything the pipeline has built from its messages (see the module docs); opaque, but
/// serialisable with serde. Use a self-describing format that keeps every `f64` bit for bit,
/// infinities included (CBOR does; JSON does not).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FusionState {
    robots: BTreeMap<String, RobotEntry>,
    trackers: BTreeMap<String, Tracker>,
    ids: BTreeMap<(String, TrackId), u64>,
    victims: BTreeMap<u64, VictimEntry>,
    merged_into: BTreeMap<u64, u64>,
    next_id: u64,
    seq: u64,
    log: VecDeque<Localized>,
    counters: Counters,
    grid: ElevationGrid,
    terrain_dirty: bool,
    terrain_refreshed_ns: Option<i64>,
    markers: BTreeMap<String, f64>,
    ranges: BTreeMap<(String, String), (f64, f64)>,
    newest_ns: i64,
}

impl FusionState {
    /// Victims held (for logs).
    pub fn victims(&self) -> usize {
        self.victims.len()
    }
}

impl Fusion {
    /// A copy of the state built so far (see [`FusionState`]). First-drop notices not yet
    /// taken are not part of it: they only feed the operator's log.
    pub fn state(&self) -> FusionState {
        FusionState {
            robots: self.robots.clone(),
            trackers: self.trackers.clone(),
            ids: self.ids.clone(),
            victims: self.victims.clone(),
            merged_into: self.merged_into.clone(),
            next_id: self.next_id,
            seq: self.seq,
            log: self.log.clone(),
            counters: self.counters.clone(),
            grid: self.grid.clone(),
            terrain_dirty: self.terrain_dirty,
            terrain_refreshed_ns: self.terrain_refreshed_ns,
            markers: self.markers.clone(),
            ranges: self.ranges.clone(),
            newest_ns: self.newest_ns,
        }
    }

    /// A pipeline built from `cfg` that continues from `state`. `cfg` must be the configuration
    /// the state was taken under (the caller checks; a different grid or tracker configuration
    /// is refused here, as far as it can be seen in the state).
    pub fn restore(cfg: FusionConfig, state: FusionState) -> Result<Fusion, FusionError> {
        let mut f = Fusion::new(cfg)?;
        if state.grid.config() != f.grid.config() {
            return Err(crate::cfg_err(
                "terrain_grid",
                format!("{:?}", state.grid.config()),
                "the saved state has another terrain grid than this configuration",
            ));
        }
        if let Some((class, t)) = state
            .trackers
            .iter()
            .find(|(_, t)| *t.config() != f.cfg.tracker)
        {
            return Err(crate::cfg_err(
                "tracker",
                class,
                format!(
                    "the saved state's tracker configuration {:?} is not this one",
                    t.config()
                ),
            ));
        }
        f.robots = state.robots;
        f.trackers = state.trackers;
        f.ids = state.ids;
        f.victims = state.victims;
        f.recently_lost = f
            .victims
            .iter()
            .filter(|(_, e)| !e.live)
            .map(|(id, _)| *id)
            .collect();
        f.merged_into = state.merged_into;
        f.next_id = state.next_id;
        f.seq = state.seq;
        f.log = state.log;
        f.counters = state.counters;
        f.grid = state.grid;
        f.terrain_dirty = state.terrain_dirty;
        f.terrain_refreshed_ns = state.terrain_refreshed_ns;
        f.markers = state.markers;
        f.ranges = state.ranges;
        f.newest_ns = state.newest_ns;
        Ok(f)
    }
}

/// serde for a 6×6 covariance (serde derives stop at arrays of 32).
pub(crate) mod cov36 {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &Option<[f64; 36]>, s: S) -> Result<S::Ok, S::Error> {
        v.as_ref().map(|a| a.as_slice()).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[f64; 36]>, D::Error> {
        match Option::<Vec<f64>>::deserialize(d)? {
            None => Ok(None),
            Some(v) => {
                let n = v.len();
                <[f64; 36]>::try_from(v)
                    .map(Some)
                    .map_err(|_| serde::de::Error::invalid_length(n, &"36 covariance entries"))
            }
        }
    }
}
