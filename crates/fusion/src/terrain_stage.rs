//! The terrain stage: marker sightings turned into elevation samples, and the map refresh.

use super::*;

impl Fusion {
    pub(crate) fn ingest_sighting(
        &mut self,
        s: &sarmap_protocol::MarkerSighting,
        recv_ns: i64,
    ) -> Result<IngestOutcome, (&'static str, String)> {
        use sarmap_terrain::{
            DroneRange, MarkerRays, MarkerSpec, ObservationNoise, Occlusion, PixelBox,
        };
        let robot = self
            .robots
            .get(&s.robot)
            .ok_or(("unknown_robot", s.robot.clone()))?;
        let Some(cam) = robot.cameras.get(&s.camera).cloned() else {
            return Err((
                "no_camera_model",
                format!("no camera model yet for {}/{}", s.robot, s.camera),
            ));
        };
        // One image may show several dropped markers, each its own sighting of the same frame.
        // An id no drop announced joins the unidentified stream, so made-up ids cannot grow the
        // frame windows without bound.
        let stream = match &s.marker {
            Some(m) if self.markers.contains_key(m) => format!("marker_sighting/{m}"),
            _ => "marker_sighting".to_owned(),
        };
        self.check_frame(&s.robot, &s.camera, &stream, s.frame, s.stamp_ns, recv_ns)?;
        let body = self.pose_at(&s.robot, s.stamp_ns);
        let Some(c2w) = cam.world_pose(body.as_ref().map(|(p, _)| p)) else {
            self.fail("marker_no_pose");
            return Ok(IngestOutcome {
                kind: "marker_sighting",
                skipped: 1,
                ..Default::default()
            });
        };
        let o = s.occlusion;
        let occlusion = match (o.top, o.bottom) {
            (false, false) => Occlusion::None,
            (true, false) => Occlusion::Top,
            (false, true) => Occlusion::Bottom,
            (true, true) => Occlusion::TopAndBottom,
        };
        let b = s.bbox;
        let pb = PixelBox {
            x_min: b.x_min,
            y_min: b.y_min,
            x_max: b.x_max,
            y_max: b.y_max,
        };
        let model = cam.model;
        let spec = match s.marker.as_ref().and_then(|m| self.markers.get(m)) {
            Some(dia) => MarkerSpec {
                diameter_m: *dia,
                diameter_sigma_m: dia * 0.012,
            },
            None => MarkerSpec::tennis_ball(),
        };
        let drone = s
            .marker
            .as_ref()
            .and_then(|m| self.ranges.get(&(m.clone(), s.robot.clone())))
            .map(|(r, sg)| DroneRange {
                horizontal_m: *r,
                sigma_m: *sg,
            });
        let result =
            MarkerRays::from_box(&pb, occlusion, |p| model.pixel_to_ray(&p)).and_then(|rays| {
                let noise =
                    ObservationNoise::pixels(self.cfg.pixel_sigma.max(0.5), model.focal_px());
                sarmap_terrain::estimate_marker(&rays, &spec, &c2w, &noise, drone.as_ref())
            });
        match result.and_then(|e| self.grid.insert_estimate(&e)) {
            Ok(_) => {
                self.terrain_dirty = true;
                self.counters.terrain_samples += 1;
                Ok(IngestOutcome {
                    kind: "marker_sighting",
                    localized: 1,
                    ..Default::default()
                })
            }
            Err(_) => {
                self.fail("marker");
                Ok(IngestOutcome {
                    kind: "marker_sighting",
                    skipped: 1,
                    ..Default::default()
                })
            }
        }
    }

    pub(crate) fn refresh_terrain(&mut self) {
        if self.terrain_dirty {
            if self.grid.refresh().is_err() {
                self.fail("terrain_refresh");
            }
            self.terrain_dirty = false;
        }
    }

    /// The terrain elevation grid, once any marker has been mapped.
    pub fn terrain(&self) -> Option<TerrainSnapshot> {
        if self.counters.terrain_samples == 0 {
            return None;
        }
        let c = self.grid.config();
        let mut elevation_m = Vec::with_capacity(c.rows * c.cols);
        let mut sigma_m = Vec::with_capacity(c.rows * c.cols);
        for row in 0..c.rows {
            for col in 0..c.cols {
                let (x, y) = self
                    .grid
                    .cell_centre(sarmap_terrain::CellIndex { row, col });
                match self.grid.height_at(x, y) {
                    Some((z, s)) => {
                        elevation_m.push(Some(z));
                        sigma_m.push(Some(s));
                    }
                    None => {
                        elevation_m.push(None);
                        sigma_m.push(None);
                    }
                }
            }
        }
        Some(TerrainSnapshot {
            v: sarmap_protocol::PROTOCOL_VERSION,
            mission: self.cfg.mission.clone(),
            stamp_ns: self.newest_ns,
            origin_enu: [c.origin_x, c.origin_y],
            cell_m: c.cell_m,
            cols: c.cols as u32,
            rows: c.rows as u32,
            elevation_m,
            sigma_m,
        })
    }

    /// Terrain height `(z, sigma)` at a point where the map has data.
    pub fn terrain_height(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        self.grid.height_at(x, y)
    }
}
