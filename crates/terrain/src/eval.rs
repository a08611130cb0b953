//! Simulated evaluation: the research's distance x elevation grid, and a rough-terrain map.
//!
//! Everything is seeded (ChaCha8) and deterministic. The simulation renders the marker's exact
//! image box with an ideal pinhole (the true image of a sphere is a conic, not a circle), then
//! adds detector noise, and runs the same estimator the service runs.

use std::fmt;

use nalgebra::{Point2, Point3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TerrainError, non_negative, positive};
use crate::grid::{ElevationGrid, GridConfig};
use crate::marker::{
    DroneRange, MarkerEstimate, MarkerRays, MarkerSpec, ObservationNoise, Occlusion, PixelBox,
    estimate_marker,
};
use crate::pinhole::{Pinhole, level_camera_pose};

/// The ground robot's camera and the detector's noise, shared by both scenarios.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorModel {
    /// Image width, px.
    pub image_width: u32,
    /// Image height, px.
    pub image_height: u32,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Camera centre height above the robot's floor, metres.
    pub camera_height_m: f64,
    /// Camera pitch below horizontal, degrees.
    pub camera_pitch_down_deg: f64,
    /// Independent one-sigma error of each box edge, px.
    pub edge_sigma_px: f64,
    /// One-sigma shift of the whole box (detector jitter), px, both axes.
    pub box_shift_sigma_px: f64,
    /// Drone horizontal-distance one-sigma, metres.
    pub drone_sigma_m: f64,
    /// Marker as assumed by the estimator; true diameters are drawn with its sigma.
    pub marker: MarkerSpec,
    /// Error of the camera height the estimator assumes (one sigma, drawn per trial), metres.
    pub camera_height_error_m: f64,
    /// Error of the camera pitch the estimator assumes (one sigma, drawn per trial), degrees.
    pub camera_pitch_error_deg: f64,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self {
            image_width: 640,
            image_height: 480,
            hfov_deg: 90.0,
            camera_height_m: 0.25,
            camera_pitch_down_deg: 0.0,
            edge_sigma_px: 0.7,
            box_shift_sigma_px: 0.5,
            drone_sigma_m: 0.02,
            marker: MarkerSpec::tennis_ball(),
            camera_height_error_m: 0.0,
            camera_pitch_error_deg: 0.0,
        }
    }
}

impl SensorModel {
    fn validate(&self) -> Result<()> {
        let e = |what, value: f64| TerrainError::EvalOption { what, value };
        if self.image_width == 0 || self.image_height == 0 {
            return Err(e("image size", 0.0));
        }
        if !(self.hfov_deg > 1.0 && self.hfov_deg < 170.0) {
            return Err(e("hfov_deg (1..170)", self.hfov_deg));
        }
        positive("camera_height_m", self.camera_height_m)?;
        if self.camera_pitch_down_deg.is_nan() || self.camera_pitch_down_deg.abs() >= 60.0 {
            return Err(e(
                "camera_pitch_down_deg (|.| < 60)",
                self.camera_pitch_down_deg,
            ));
        }
        non_negative("edge_sigma_px", self.edge_sigma_px)?;
        non_negative("box_shift_sigma_px", self.box_shift_sigma_px)?;
        non_negative("drone_sigma_m", self.drone_sigma_m)?;
        positive("marker diameter_m", self.marker.diameter_m)?;
        non_negative("marker diameter_sigma_m", self.marker.diameter_sigma_m)?;
        non_negative("camera_height_error_m", self.camera_height_error_m)?;
        non_negative("camera_pitch_error_deg", self.camera_pitch_error_deg)?;
        Ok(())
    }

    fn camera(&self) -> Pinhole {
        Pinhole::from_hfov(
            self.image_width,
            self.image_height,
            self.hfov_deg.to_radians(),
        )
    }

    /// The noise model handed to the estimator, matching the simulated detector.
    fn observation_noise(&self, cam: &Pinhole) -> ObservationNoise {
        ObservationNoise {
            pixel_sigma_px: self.edge_sigma_px,
            common_shift_sigma_px: self.box_shift_sigma_px,
            focal_px: cam.f,
            camera_z_sigma_m: self.camera_height_error_m,
            camera_tilt_sigma_rad: self.camera_pitch_error_deg.to_radians(),
        }
    }
}

/// Options of [`evaluate_grid`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalOptions {
    /// RNG seed.
    pub seed: u64,
    /// Trials per cell and condition.
    pub trials: usize,
    /// Horizontal distances robot -> marker, metres.
    pub distances_m: Vec<f64>,
    /// Elevations of the ground under the marker above the robot's floor, metres.
    pub elevations_m: Vec<f64>,
    /// Markers lie at a bearing drawn uniformly in +- this, degrees (0 = straight ahead).
    pub bearing_spread_deg: f64,
    /// Fraction of the marker's height hidden at the bottom in the "occluded" condition.
    pub occluded_fraction: f64,
    /// Camera and detector.
    pub sensor: SensorModel,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            seed: 6,
            trials: 1000,
            distances_m: vec![1.0, 2.0, 3.0, 4.0],
            elevations_m: vec![0.25, 0.5, 0.75],
            bearing_spread_deg: 20.0,
            occluded_fraction: 0.4,
            sensor: SensorModel::default(),
        }
    }
}

/// One evaluated condition of one grid cell.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConditionResult {
    /// Mean of |z_est - z| / z.
    pub mean_rel_error: f64,
    /// 95th percentile of |z_est - z| / z.
    pub p95_rel_error: f64,
    /// Mean signed error, metres (bias).
    pub bias_m: f64,
    /// RMS error, metres.
    pub rmse_m: f64,
    /// Mean reported sigma_z, metres.
    pub mean_sigma_m: f64,
    /// Fraction of trials with |error| <= 2 sigma_z (0.954 if calibrated and Gaussian).
    pub within_2sigma: f64,
    /// Trials that produced an estimate.
    pub trials: usize,
    /// Trials where the marker was out of view or the estimator refused.
    pub failures: usize,
}

/// Results of one (distance, elevation) cell.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// Horizontal distance, metres.
    pub distance_m: f64,
    /// True elevation, metres.
    pub elevation_m: f64,
    /// Ground robot alone, marker fully visible.
    pub ground_only: ConditionResult,
    /// With the drone's horizontal distance, marker fully visible.
    pub with_drone: ConditionResult,
    /// Ground robot alone, bottom of the marker hidden.
    pub ground_only_occluded: ConditionResult,
    /// With the drone's distance, bottom hidden.
    pub with_drone_occluded: ConditionResult,
}

/// Report of [`evaluate_grid`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TerrainReport {
    /// The options used.
    pub options: EvalOptions,
    /// Focal length of the simulated camera, px.
    pub focal_px: f64,
    /// One row per (distance, elevation).
    pub cells: Vec<CellResult>,
    /// Worst mean relative error, ground robot alone (visible marker).
    pub worst_ground_only: f64,
    /// Worst mean relative error with the drone (visible marker).
    pub worst_with_drone: f64,
    /// Research's worst relative error, ground robot alone.
    pub research_ground_only: f64,
    /// Research's worst relative error with the drone.
    pub research_with_drone: f64,
}

/// Research figures the evaluation is compared with.
const RESEARCH_GROUND_ONLY: f64 = 0.35;
const RESEARCH_WITH_DRONE: f64 = 0.13;

struct Trial {
    est: Option<MarkerEstimate>,
    truth_z: f64,
}

/// Simulate one sighting: the true marker `centre_xy` with its ground at `ground_z`, seen from
/// `cam_pos` looking along `yaw`. Returns None when the marker is out of view or refused.
#[allow(clippy::too_many_arguments)]
fn sight(
    rng: &mut ChaCha8Rng,
    s: &SensorModel,
    cam: &Pinhole,
    cam_pos: Point3<f64>,
    yaw: f64,
    marker_xy: (f64, f64),
    ground_z: f64,
    drone: bool,
    occluded_fraction: f64,
) -> Option<MarkerEstimate> {
    let mut n = || rng.sample::<f64, _>(StandardNormal);
    let true_d = s.marker.diameter_m + s.marker.diameter_sigma_m * n();
    let centre = Point3::new(marker_xy.0, marker_xy.1, ground_z + 0.5 * true_d);
    let pitch = s.camera_pitch_down_deg.to_radians();
    let true_pose = level_camera_pose(cam_pos, yaw, pitch);
    let b = cam.sphere_box(&true_pose, &centre, 0.5 * true_d)?;
    let (sx, sy) = (s.box_shift_sigma_px * n(), s.box_shift_sigma_px * n());
    let e = s.edge_sigma_px;
    let mut bbox = PixelBox {
        x_min: b.x_min + sx + e * n(),
        x_max: b.x_max + sx + e * n(),
        y_min: b.y_min + sy + e * n(),
        y_max: b.y_max + sy + e * n(),
    };
    let occlusion = if occluded_fraction > 0.0 {
        bbox.y_max -= occluded_fraction * (b.y_max - b.y_min);
        Occlusion::Bottom
    } else {
        Occlusion::None
    };
    // The estimator works with the pose it believes, which may be off by the pose error.
    let believed_pos = Point3::new(
        cam_pos.x,
        cam_pos.y,
        cam_pos.z + s.camera_height_error_m * n(),
    );
    let believed_pitch = pitch + s.camera_pitch_error_deg.to_radians() * n();
    let believed = level_camera_pose(believed_pos, yaw, believed_pitch);
    let horizontal = (centre.x - cam_pos.x).hypot(centre.y - cam_pos.y);
    let range = drone.then(|| DroneRange {
        horizontal_m: (horizontal + s.drone_sigma_m * n()).max(1e-3),
        sigma_m: s.drone_sigma_m,
    });
    let rays =
        MarkerRays::from_box(&bbox, occlusion, |p: Point2<f64>| cam.pixel_to_ray(&p)).ok()?;
    estimate_marker(
        &rays,
        &s.marker,
        &believed,
        &s.observation_noise(cam),
        range.as_ref(),
    )
    .ok()
}

fn summarise(trials: &[Trial], failures: usize) -> ConditionResult {
    let mut rel = Vec::with_capacity(trials.len());
    let (mut bias, mut sq, mut sig, mut within) = (0.0, 0.0, 0.0, 0usize);
    for t in trials {
        if let Some(e) = &t.est {
            let err = e.ground.z - t.truth_z;
            rel.push(err.abs() / t.truth_z);
            bias += err;
            sq += err * err;
            sig += e.sigma_z;
            if err.abs() <= 2.0 * e.sigma_z {
                within += 1;
            }
        }
    }
    let n = rel.len().max(1) as f64;
    rel.sort_by(f64::total_cmp);
    let p95 = rel
        .get(((rel.len() as f64 * 0.95) as usize).min(rel.len().saturating_sub(1)))
        .copied()
        .unwrap_or(f64::NAN);
    ConditionResult {
        mean_rel_error: if rel.is_empty() {
            f64::NAN
        } else {
            rel.iter().sum::<f64>() / n
        },
        p95_rel_error: p95,
        bias_m: bias / n,
        rmse_m: (sq / n).sqrt(),
        mean_sigma_m: sig / n,
        within_2sigma: within as f64 / n,
        trials: rel.len(),
        failures,
    }
}

/// Simulated marker drops on the research's grid (distances x elevations), with and without the
/// drone's distance, marker fully visible and with its bottom hidden.
pub fn evaluate_grid(opts: &EvalOptions) -> Result<TerrainReport> {
    let s = &opts.sensor;
    s.validate()?;
    let e = |what, value: f64| TerrainError::EvalOption { what, value };
    if opts.trials == 0 || opts.trials > 1_000_000 {
        return Err(e("trials (1..=1e6)", opts.trials as f64));
    }
    if opts.distances_m.is_empty() || opts.elevations_m.is_empty() {
        return Err(e("distances/elevations (empty)", 0.0));
    }
    for &d in &opts.distances_m {
        positive("distance", d)?;
    }
    for &z in &opts.elevations_m {
        positive("elevation (relative error needs z > 0)", z)?;
    }
    non_negative("bearing_spread_deg", opts.bearing_spread_deg)?;
    if !(0.0..0.9).contains(&opts.occluded_fraction) {
        return Err(e("occluded_fraction (0..0.9)", opts.occluded_fraction));
    }
    let cam = s.camera();
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let cam_pos = Point3::new(0.0, 0.0, s.camera_height_m);
    let spread = opts.bearing_spread_deg.to_radians();
    let mut cells = Vec::new();
    for &d in &opts.distances_m {
        for &z in &opts.elevations_m {
            let mut run = |drone: bool, occ: f64| {
                let mut trials = Vec::with_capacity(opts.trials);
                let mut failures = 0;
                for _ in 0..opts.trials {
                    let bearing = if spread > 0.0 {
                        rng.random_range(-spread..=spread)
                    } else {
                        0.0
                    };
                    let xy = (d * bearing.cos(), d * bearing.sin());
                    match sight(&mut rng, s, &cam, cam_pos, 0.0, xy, z, drone, occ) {
                        Some(est) => trials.push(Trial {
                            est: Some(est),
                            truth_z: z,
                        }),
                        None => failures += 1,
                    }
                }
                summarise(&trials, failures)
            };
            let ground_only = run(false, 0.0);
            let with_drone = run(true, 0.0);
            let ground_only_occluded = run(false, opts.occluded_fraction);
            let with_drone_occluded = run(true, opts.occluded_fraction);
            cells.push(CellResult {
                distance_m: d,
                elevation_m: z,
                ground_only,
                with_drone,
                ground_only_occluded,
                with_drone_occluded,
            });
        }
    }
    let worst = |f: fn(&CellResult) -> f64| cells.iter().map(f).fold(0.0, f64::max);
    Ok(TerrainReport {
        options: opts.clone(),
        focal_px: cam.f,
        worst_ground_only: worst(|c| c.ground_only.mean_rel_error),
        worst_with_drone: worst(|c| c.with_drone.mean_rel_error),
        research_ground_only: RESEARCH_GROUND_ONLY,
        research_with_drone: RESEARCH_WITH_DRONE,
        cells,
    })
}

impl fmt::Display for TerrainReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.options.sensor;
        writeln!(
            f,
            "Terrain elevation from a {:.1} cm marker: mean relative error of the ground elevation",
            100.0 * s.marker.diameter_m
        )?;
        writeln!(
            f,
            "camera {}x{} hfov {:.0} deg (f = {:.0} px) at {:.2} m, pitch {:.1} deg down; edge sigma {:.2} px, box jitter {:.2} px; drone sigma {:.0} mm; {} trials/cell, seed {}",
            s.image_width,
            s.image_height,
            s.hfov_deg,
            self.focal_px,
            s.camera_height_m,
            s.camera_pitch_down_deg,
            s.edge_sigma_px,
            s.box_shift_sigma_px,
            1000.0 * s.drone_sigma_m,
            self.options.trials,
            self.options.seed
        )?;
        writeln!(
            f,
            "{:>6} {:>6} | {:>8} {:>8} | {:>8} {:>8} | {:>9} {:>9} | {:>7}",
            "dist m",
            "elev m",
            "ground",
            "+drone",
            "gr. occl",
            "+dr occl",
            "ground 2s",
            "+drone 2s",
            "fails"
        )?;
        let pct = |v: f64| format!("{:.1} %", 100.0 * v);
        for c in &self.cells {
            writeln!(
                f,
                "{:>6.2} {:>6.2} | {:>8} {:>8} | {:>8} {:>8} | {:>9} {:>9} | {:>7}",
                c.distance_m,
                c.elevation_m,
                pct(c.ground_only.mean_rel_error),
                pct(c.with_drone.mean_rel_error),
                pct(c.ground_only_occluded.mean_rel_error),
                pct(c.with_drone_occluded.mean_rel_error),
                pct(c.ground_only.within_2sigma),
                pct(c.with_drone.within_2sigma),
                c.ground_only.failures
                    + c.with_drone.failures
                    + c.ground_only_occluded.failures
                    + c.with_drone_occluded.failures,
            )?;
        }
        writeln!(
            f,
            "worst: ground robot alone {} (research: up to {}), with drone distance {} (research: under {})",
            pct(self.worst_ground_only),
            pct(self.research_ground_only),
            pct(self.worst_with_drone),
            pct(self.research_with_drone)
        )?;
        write!(
            f,
            "occl = bottom {:.0} % of the marker hidden; 2s = share of trials within 2 reported sigma",
            100.0 * self.options.occluded_fraction
        )
    }
}

/// Options of [`evaluate_rough_terrain`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoughOptions {
    /// RNG seed.
    pub seed: u64,
    /// Markers are dropped on a jittered `n x n` lattice over the area.
    pub markers_per_side: usize,
    /// Side of the square area, metres (origin at its south-west corner).
    pub area_m: f64,
    /// Grid cell size, metres.
    pub cell_m: f64,
    /// Sightings of each marker (from different robot positions).
    pub sightings_per_marker: usize,
    /// Use the drone's horizontal distance.
    pub with_drone: bool,
    /// Camera and detector.
    pub sensor: SensorModel,
}

impl Default for RoughOptions {
    fn default() -> Self {
        Self {
            seed: 7,
            markers_per_side: 7,
            area_m: 10.0,
            cell_m: 0.25,
            sightings_per_marker: 2,
            with_drone: true,
            sensor: SensorModel::default(),
        }
    }
}

/// Error statistics of the map against truth at a set of points.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapError {
    /// Points where the map had data.
    pub points: usize,
    /// Points checked.
    pub checked: usize,
    /// RMS error, metres.
    pub rmse_m: f64,
    /// Largest absolute error, metres.
    pub max_abs_m: f64,
    /// Fraction with |error| <= 2 reported sigma.
    pub within_2sigma: f64,
}

/// Report of [`evaluate_rough_terrain`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoughReport {
    /// The options used.
    pub options: RoughOptions,
    /// Markers that were sighted at least once.
    pub markers_sighted: usize,
    /// Sightings fused.
    pub sightings: usize,
    /// RMS error of the single-sighting elevation estimates, metres.
    pub estimate_rmse_m: f64,
    /// GP length scale chosen by marginal likelihood, metres.
    pub length_scale_m: f64,
    /// Map error at the true marker positions.
    pub at_markers: MapError,
    /// Map error on a 0.25 m lattice away from markers (>= 0.3 m), excluding the step band.
    pub between_markers_smooth: MapError,
    /// Map error within 0.5 m of the step edge (away from markers).
    pub near_step: MapError,
}

/// The synthetic terrain of the rough scenario: a 4 % slope rising east, a 0.25 m step up
/// along y = 6.5 m, and a 0.35 m Gaussian mound (sigma 0.9 m) at (3, 3). Metres, ENU.
pub fn rough_truth(x: f64, y: f64) -> f64 {
    let slope = 0.04 * x;
    let step = if y >= STEP_Y { 0.25 } else { 0.0 };
    let r2 = (x - 3.0).powi(2) + (y - 3.0).powi(2);
    let mound = 0.35 * (-r2 / (2.0 * 0.9 * 0.9)).exp();
    slope + step + mound
}

const STEP_Y: f64 = 6.5;

/// True when the straight line from `a` to `b` clears the terrain (by 1 cm).
fn line_of_sight(a: &Point3<f64>, b: &Point3<f64>) -> bool {
    (1..40).all(|k| {
        let t = k as f64 / 40.0;
        let p = a + (b - a) * t;
        p.z > rough_truth(p.x, p.y) + 0.01
    })
}

fn map_error(grid: &ElevationGrid, pts: &[(f64, f64)]) -> MapError {
    let (mut n, mut sq, mut mx, mut within) = (0usize, 0.0, 0.0f64, 0usize);
    for &(x, y) in pts {
        if let Some((z, s)) = grid.height_at(x, y) {
            let err = z - rough_truth(x, y);
            n += 1;
            sq += err * err;
            mx = mx.max(err.abs());
            if err.abs() <= 2.0 * s {
                within += 1;
            }
        }
    }
    let d = n.max(1) as f64;
    MapError {
        points: n,
        checked: pts.len(),
        rmse_m: (sq / d).sqrt(),
        max_abs_m: mx,
        within_2sigma: within as f64 / d,
    }
}

/// Markers dropped over [`rough_truth`], each seen by the ground robot from random nearby
/// positions (1–4 m, clear line of sight, camera 0.25 m above the local ground, level), fused into
/// an [`ElevationGrid`] and compared with the truth.
pub fn evaluate_rough_terrain(opts: &RoughOptions) -> Result<RoughReport> {
    let s = &opts.sensor;
    s.validate()?;
    let e = |what, value: f64| TerrainError::EvalOption { what, value };
    if opts.markers_per_side == 0 || opts.markers_per_side > 100 {
        return Err(e(
            "markers_per_side (1..=100)",
            opts.markers_per_side as f64,
        ));
    }
    if opts.sightings_per_marker == 0 || opts.sightings_per_marker > 100 {
        return Err(e(
            "sightings_per_marker (1..=100)",
            opts.sightings_per_marker as f64,
        ));
    }
    positive("area_m", opts.area_m)?;
    positive("cell_m", opts.cell_m)?;
    let cells = (opts.area_m / opts.cell_m).ceil();
    if cells > 4000.0 {
        return Err(e("area_m / cell_m (<= 4000)", cells));
    }
    let cells = cells as usize;
    let cam = s.camera();
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut grid = ElevationGrid::new(GridConfig::new(0.0, 0.0, opts.cell_m, cells, cells))?;
    let n = opts.markers_per_side;
    let spacing = opts.area_m / n as f64;
    let mut markers = Vec::new();
    let (mut sightings, mut sq) = (0usize, 0.0);
    for i in 0..n {
        for j in 0..n {
            let mx = (i as f64 + 0.5 + rng.random_range(-0.3..0.3)) * spacing;
            let my = (j as f64 + 0.5 + rng.random_range(-0.3..0.3)) * spacing;
            let gz = rough_truth(mx, my);
            let mut seen = false;
            for _ in 0..opts.sightings_per_marker {
                // Find a robot position with a clear view; give up after a few tries.
                for _ in 0..30 {
                    let dist = rng.random_range(1.0..4.0);
                    let bearing: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                    let rx = mx - dist * bearing.cos();
                    let ry = my - dist * bearing.sin();
                    if !(0.0..opts.area_m).contains(&rx) || !(0.0..opts.area_m).contains(&ry) {
                        continue;
                    }
                    let cam_pos = Point3::new(rx, ry, rough_truth(rx, ry) + s.camera_height_m);
                    let target = Point3::new(mx, my, gz + 0.5 * s.marker.diameter_m);
                    if !line_of_sight(&cam_pos, &target) {
                        continue;
                    }
                    let Some(est) = sight(
                        &mut rng,
                        s,
                        &cam,
                        cam_pos,
                        bearing,
                        (mx, my),
                        gz,
                        opts.with_drone,
                        0.0,
                    ) else {
                        continue;
                    };
                    if grid.insert_estimate(&est).is_ok() {
                        sightings += 1;
                        sq += (est.ground.z - gz).powi(2);
                        seen = true;
                    }
                    break;
                }
            }
            if seen {
                markers.push((mx, my));
            }
        }
    }
    let length_scale_m = grid.fit_length_scale(&[0.5, 0.75, 1.0, 1.5, 2.0, 3.0])?;
    let mut smooth = Vec::new();
    let mut step = Vec::new();
    let lattice = (opts.area_m / 0.25).floor() as usize;
    for a in 0..lattice {
        for b in 0..lattice {
            let (x, y) = ((a as f64 + 0.5) * 0.25, (b as f64 + 0.5) * 0.25);
            if markers.iter().any(|m| (m.0 - x).hypot(m.1 - y) < 0.3) {
                continue;
            }
            if (y - STEP_Y).abs() < 0.5 {
                step.push((x, y));
            } else {
                smooth.push((x, y));
            }
        }
    }
    Ok(RoughReport {
        options: opts.clone(),
        markers_sighted: markers.len(),
        sightings,
        estimate_rmse_m: (sq / sightings.max(1) as f64).sqrt(),
        length_scale_m,
        at_markers: map_error(&grid, &markers),
        between_markers_smooth: map_error(&grid, &smooth),
        near_step: map_error(&grid, &step),
    })
}

impl fmt::Display for RoughReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "Rough terrain ({} m square: 4 % slope, 0.25 m step, 0.35 m mound), {} markers sighted, {} sightings, drone distance {}",
            self.options.area_m,
            self.markers_sighted,
            self.sightings,
            if self.options.with_drone { "on" } else { "off" }
        )?;
        writeln!(
            f,
            "single-sighting elevation RMSE {:.1} mm; GP length scale {:.2} m",
            1000.0 * self.estimate_rmse_m,
            self.length_scale_m
        )?;
        writeln!(
            f,
            "{:<22} {:>7} {:>9} {:>9} {:>7}",
            "map vs truth", "points", "RMSE mm", "max mm", "2 sigma"
        )?;
        for (name, m) in [
            ("at markers", &self.at_markers),
            ("between, smooth", &self.between_markers_smooth),
            ("between, near step", &self.near_step),
        ] {
            writeln!(
                f,
                "{:<22} {:>3}/{:<3} {:>9.1} {:>9.1} {:>6.1}%",
                name,
                m.points,
                m.checked,
                1000.0 * m.rmse_m,
                1000.0 * m.max_abs_m,
                100.0 * m.within_2sigma
            )?;
        }
        Ok(())
    }
}
