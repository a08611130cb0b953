//! Elevation map: marker estimates fused into a grid with per-cell uncertainty.
//!
//! Two layers, chosen so each does what it is good at:
//! 1. **Data cells** (inverse-variance): every estimate falling in a cell is combined as
//!    `z = sum(w z) / sum(w)`, `sigma^2 = 1 / sum(w)`, `w = 1 / sigma_i^2`. Exact for repeated
//!    sightings of the same marker and cheap to update.
//! 2. **Gaussian-process interpolation** between data cells: a zero-mean GP on the residual from
//!    a mean surface (the flat prior floor, or a weighted least-squares plane through the data),
//!    squared-exponential kernel `k(a, b) = s_f^2 exp(-|a - b|^2 / (2 l^2))`, each data cell a
//!    noisy observation with variance `sigma^2 + nugget^2` (the nugget stands for terrain
//!    roughness inside a cell). Every cell gets a posterior mean and variance; the variance grows
//!    back to `s_f^2` away from data.
//!
//! Prior behaviour, explicitly: where the posterior sigma exceeds `max_sigma_m` (far from any
//! marker) or outside the grid, [`ElevationGrid::height_at`] returns `None` — the map has no
//! data there and callers keep their flat-floor assumption. [`ElevationGrid::height_or_prior`]
//! makes that fallback explicit: `prior_z +- prior_sigma_m`, tagged [`HeightSource::Prior`].
//!
//! Layout: cell `(row, col)` covers `x in [origin_x + col*cell, origin_x + (col+1)*cell)`,
//! `y in [origin_y + row*cell, ...)`; row 0 is the southmost row; arrays are row-major.
//! World frame: local ENU, metres.

use nalgebra::{DMatrix, DVector, Matrix3, Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TerrainError, finite, non_negative, positive};
use crate::marker::MarkerEstimate;

/// Mean surface the Gaussian process interpolates around.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeanSurface {
    /// The flat prior floor `prior_z`.
    Flat,
    /// Weighted least-squares plane through the data cells (flat when fewer than 3 or collinear).
    #[default]
    Plane,
}

/// Shape and interpolation settings of an [`ElevationGrid`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridConfig {
    /// x (east) of the grid's south-west corner, metres.
    pub origin_x: f64,
    /// y (north) of the grid's south-west corner, metres.
    pub origin_y: f64,
    /// Cell edge length, metres.
    pub cell_m: f64,
    /// Number of rows (along y).
    pub rows: usize,
    /// Number of columns (along x).
    pub cols: usize,
    /// Flat-floor prior elevation, metres (the fallback where there is no data).
    pub prior_z: f64,
    /// GP signal sigma `s_f`: how far the terrain may depart from the mean surface, metres.
    pub prior_sigma_m: f64,
    /// GP length scale `l`, metres: distance over which elevations stay correlated.
    pub length_scale_m: f64,
    /// Terrain roughness inside one cell, added to each data cell's variance, metres.
    pub nugget_sigma_m: f64,
    /// Cells whose posterior sigma exceeds this count as "no data" for `height_at`, metres.
    pub max_sigma_m: f64,
    /// Mean surface of the GP.
    pub mean: MeanSurface,
}

impl GridConfig {
    /// A `rows x cols` grid of `cell_m` cells from `(origin_x, origin_y)`, defaults elsewhere:
    /// prior floor z = 0 +- 0.3 m, length scale 1.5 m, nugget 1 cm, max sigma 0.18 m, plane mean.
    pub fn new(origin_x: f64, origin_y: f64, cell_m: f64, rows: usize, cols: usize) -> Self {
        Self {
            origin_x,
            origin_y,
            cell_m,
            rows,
            cols,
            prior_z: 0.0,
            prior_sigma_m: 0.3,
            length_scale_m: 1.5,
            nugget_sigma_m: 0.01,
            max_sigma_m: 0.18,
            mean: MeanSurface::Plane,
        }
    }

    /// Check every setting; the grid refuses unusable configurations.
    pub fn validate(&self) -> Result<()> {
        finite("origin_x", self.origin_x)?;
        finite("origin_y", self.origin_y)?;
        positive("cell_m", self.cell_m)?;
        finite("prior_z", self.prior_z)?;
        positive("prior_sigma_m", self.prior_sigma_m)?;
        positive("length_scale_m", self.length_scale_m)?;
        non_negative("nugget_sigma_m", self.nugget_sigma_m)?;
        positive("max_sigma_m", self.max_sigma_m)?;
        const MAX_CELLS: usize = 16_000_000;
        if self.rows == 0 || self.cols == 0 || self.rows.saturating_mul(self.cols) > MAX_CELLS {
            return Err(TerrainError::GridConfig {
                what: "rows*cols (must be 1..=16e6)",
                value: self.rows as f64 * self.cols as f64,
            });
        }
        Ok(())
    }
}

/// Where a height came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeightSource {
    /// The fused map (posterior sigma within `max_sigma_m`).
    Map,
    /// The flat-floor prior: no data near this point.
    Prior,
}

/// A terrain height with its one-sigma error.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeightSample {
    /// Elevation, metres.
    pub z: f64,
    /// One-sigma error, metres.
    pub sigma: f64,
    /// Map or prior.
    pub source: HeightSource,
}

/// Index of a grid cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CellIndex {
    /// Row (0 = south).
    pub row: usize,
    /// Column (0 = west).
    pub col: usize,
}

/// The fused elevation map (serialisable whole, for the base station's snapshots).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ElevationGrid {
    config: GridConfig,
    sum_w: Vec<f64>,
    sum_wz: Vec<f64>,
    count: Vec<u32>,
    post_z: Vec<f64>,
    post_sigma: Vec<f64>,
    stale: bool,
}

/// Side of the square tiles of cells that [`ElevationGrid::refresh`] solves together.
pub const TILE: usize = 8;

/// Data within this many length scales of a tile condition its cells' posterior.
pub const LOCAL_REACH: f64 = 6.0;

impl ElevationGrid {
    /// An empty grid (every cell at the prior).
    pub fn new(config: GridConfig) -> Result<Self> {
        config.validate()?;
        let n = config.rows * config.cols;
        Ok(Self {
            config,
            sum_w: vec![0.0; n],
            sum_wz: vec![0.0; n],
            count: vec![0; n],
            post_z: vec![config.prior_z; n],
            post_sigma: vec![config.prior_sigma_m; n],
            stale: false,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &GridConfig {
        &self.config
    }

    /// True when measurements were added since the last [`Self::refresh`].
    pub fn is_stale(&self) -> bool {
        self.stale
    }

    /// Cell containing world `(x, y)`, None outside the grid.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<CellIndex> {
        let c = &self.config;
        let u = (x - c.origin_x) / c.cell_m;
        let v = (y - c.origin_y) / c.cell_m;
        if !(u.is_finite() && v.is_finite()) || u < 0.0 || v < 0.0 {
            return None;
        }
        let (col, row) = (u.floor() as usize, v.floor() as usize);
        (col < c.cols && row < c.rows).then_some(CellIndex { row, col })
    }

    /// World (x, y) of a cell's centre.
    pub fn cell_centre(&self, cell: CellIndex) -> (f64, f64) {
        let c = &self.config;
        (
            c.origin_x + (cell.col as f64 + 0.5) * c.cell_m,
            c.origin_y + (cell.row as f64 + 0.5) * c.cell_m,
        )
    }

    fn idx(&self, cell: CellIndex) -> usize {
        cell.row * self.config.cols + cell.col
    }

    /// Add one elevation measurement `z +- sigma` at world `(x, y)`; marks the map stale.
    pub fn insert(&mut self, x: f64, y: f64, z: f64, sigma: f64) -> Result<CellIndex> {
        finite("measurement x", x)?;
        finite("measurement y", y)?;
        finite("measurement z", z)?;
        positive("measurement sigma", sigma)?;
        let cell = self
            .cell_of(x, y)
            .ok_or(TerrainError::OutsideGrid { x, y })?;
        let i = self.idx(cell);
        let w = 1.0 / (sigma * sigma);
        self.sum_w[i] += w;
        self.sum_wz[i] += w * z;
        self.count[i] += 1;
        self.stale = true;
        Ok(cell)
    }

    /// Add a marker estimate (its ground point and elevation sigma).
    pub fn insert_estimate(&mut self, e: &MarkerEstimate) -> Result<CellIndex> {
        self.insert(e.ground.x, e.ground.y, e.ground.z, e.sigma_z)
    }

    /// Inverse-variance data of one cell: `(z, sigma, count)`, None when it has no measurement.
    pub fn cell_data(&self, cell: CellIndex) -> Option<(f64, f64, u32)> {
        if cell.row >= self.config.rows || cell.col >= self.config.cols {
            return None;
        }
        let i = self.idx(cell);
        (self.count[i] > 0).then(|| {
            (
                self.sum_wz[i] / self.sum_w[i],
                self.sum_w[i].recip().sqrt(),
                self.count[i],
            )
        })
    }

    /// Posterior `(z, sigma)` of one cell (prior-dominated cells included).
    pub fn cell_posterior(&self, cell: CellIndex) -> Option<(f64, f64)> {
        if cell.row >= self.config.rows || cell.col >= self.config.cols {
            return None;
        }
        let i = self.idx(cell);
        Some((self.post_z[i], self.post_sigma[i]))
    }

    fn data(&self) -> Vec<(f64, f64, f64, f64)> {
        let mut out = Vec::new();
        for row in 0..self.config.rows {
            for col in 0..self.config.cols {
                let cell = CellIndex { row, col };
                if let Some((z, s, _)) = self.cell_data(cell) {
                    let (x, y) = self.cell_centre(cell);
                    let var = s * s + self.config.nugget_sigma_m.powi(2);
                    out.push((x, y, z, var));
                }
            }
        }
        out
    }

    /// Mean-surface coefficients `(a, b, c)`: `m(x, y) = a + b (x - x0) + c (y - y0)`, with
    /// `(x0, y0)` the grid origin (keeps the normal equations well scaled).
    fn mean_surface(&self, data: &[(f64, f64, f64, f64)]) -> (f64, f64, f64) {
        let flat = (self.config.prior_z, 0.0, 0.0);
        if self.config.mean == MeanSurface::Flat || data.len() < 3 {
            return flat;
        }
        let (ox, oy) = (self.config.origin_x, self.config.origin_y);
        let mut ata = Matrix3::zeros();
        let mut atb = Vector3::zeros();
        for &(x, y, z, var) in data {
            let a = Vector3::new(1.0, x - ox, y - oy);
            let w = 1.0 / var;
            ata += a * a.transpose() * w;
            atb += a * (w * z);
        }
        // Collinear data (all markers on a line) leave the cross-slope undetermined.
        let eig = ata.symmetric_eigenvalues();
        let (lo, hi) = (eig.min(), eig.max());
        if lo.is_nan() || lo <= 1e-9 * hi {
            return flat;
        }
        match ata.cholesky() {
            Some(ch) => {
                let s = ch.solve(&atb);
                (s[0], s[1], s[2])
            }
            None => flat,
        }
    }

    /// Recompute every cell's posterior from the data cells.
    ///
    /// The GP is solved per tile of [`TILE`]x[`TILE`] cells, conditioned on the data cells
    /// within [`LOCAL_REACH`] length scales of the tile (the kernel there is below 2e-8 of the
    /// prior variance), so the cost is O(tiles * (m^3 + TILE^2 m^2)) for m data cells near a
    /// tile instead of O(cells * n^2) for all n: a site-wide map stays cheap as markers
    /// accumulate. Tiles with no data that near keep the mean surface and the prior sigma.
    /// The test against the global solve bounds the difference.
    pub fn refresh(&mut self) -> Result<()> {
        let c = self.config;
        let data = self.data();
        let (a, b, cc) = self.mean_surface(&data);
        let (ox, oy) = (c.origin_x, c.origin_y);
        let mean = |x: f64, y: f64| a + b * (x - ox) + cc * (y - oy);
        let sf2 = c.prior_sigma_m * c.prior_sigma_m;
        let inv_2l2 = 1.0 / (2.0 * c.length_scale_m * c.length_scale_m);
        let kern = |dx: f64, dy: f64| sf2 * (-(dx * dx + dy * dy) * inv_2l2).exp();
        let local_reach = LOCAL_REACH * c.length_scale_m;
        let resid: Vec<f64> = data.iter().map(|d| d.2 - mean(d.0, d.1)).collect();
        let mut local = Vec::new();
        let mut solved: Option<(Vec<usize>, DMatrix<f64>, DVector<f64>)> = None;
        for tile_row in (0..c.rows).step_by(TILE) {
            for tile_col in (0..c.cols).step_by(TILE) {
                let (rows, cols) = (
                    tile_row..(tile_row + TILE).min(c.rows),
                    tile_col..(tile_col + TILE).min(c.cols),
                );
                let lo = self.cell_centre(CellIndex {
                    row: rows.start,
                    col: cols.start,
                });
                let hi = self.cell_centre(CellIndex {
                    row: rows.end - 1,
                    col: cols.end - 1,
                });
                // Distance from a point to the tile's box of cell centres.
                let gap = |x: f64, y: f64| {
                    let dx = (lo.0 - x).max(x - hi.0).max(0.0);
                    let dy = (lo.1 - y).max(y - hi.1).max(0.0);
                    dx.hypot(dy)
                };
                local.clear();
                local.extend((0..data.len()).filter(|&j| gap(data[j].0, data[j].1) <= local_reach));
                if local.is_empty() {
                    for row in rows.clone() {
                        for col in cols.clone() {
                            let cell = CellIndex { row, col };
                            let i = self.idx(cell);
                            let (x, y) = self.cell_centre(cell);
                            self.post_z[i] = mean(x, y);
                            self.post_sigma[i] = c.prior_sigma_m;
                        }
                    }
                    continue;
                }
                let m = local.len();
                // Neighbouring tiles often see the same data (always, on a site smaller than
                // the reach): factor once per distinct set.
                if solved.as_ref().is_none_or(|(set, _, _)| *set != local) {
                    let k = DMatrix::from_fn(m, m, |i, j| {
                        let (p, q) = (&data[local[i]], &data[local[j]]);
                        let v = kern(p.0 - q.0, p.1 - q.1);
                        if i == j { v + p.3 } else { v }
                    });
                    let chol = k.cholesky().ok_or(TerrainError::GpSolve { n: m })?;
                    let alpha = chol.solve(&DVector::from_fn(m, |i, _| resid[local[i]]));
                    solved = Some((local.clone(), chol.l(), alpha));
                }
                let Some((_, l, alpha)) = solved.as_ref() else {
                    continue;
                };
                let mut kstar = DVector::zeros(m);
                let mut v = DVector::zeros(m);
                for row in rows.clone() {
                    for col in cols.clone() {
                        let cell = CellIndex { row, col };
                        let i = self.idx(cell);
                        let (x, y) = self.cell_centre(cell);
                        for (kj, &j) in kstar.iter_mut().zip(&local) {
                            *kj = kern(x - data[j].0, y - data[j].1);
                        }
                        self.post_z[i] = mean(x, y) + kstar.dot(alpha);
                        // In place on a reused buffer: this loop runs once per cell.
                        v.copy_from(&kstar);
                        if !l.solve_lower_triangular_mut(&mut v) {
                            return Err(TerrainError::GpSolve { n: m });
                        }
                        self.post_sigma[i] = (sf2 - v.norm_squared()).max(0.0).sqrt();
                    }
                }
            }
        }
        self.stale = false;
        Ok(())
    }

    /// Log marginal likelihood of the data cells under length scale `l` (for model selection).
    pub fn log_marginal_likelihood(&self, length_scale_m: f64) -> Result<f64> {
        positive("length_scale_m", length_scale_m)?;
        let data = self.data();
        let n = data.len();
        if n == 0 {
            return Ok(0.0);
        }
        let (a, b, cc) = self.mean_surface(&data);
        let (ox, oy) = (self.config.origin_x, self.config.origin_y);
        let sf2 = self.config.prior_sigma_m.powi(2);
        let inv_2l2 = 1.0 / (2.0 * length_scale_m * length_scale_m);
        let k = DMatrix::from_fn(n, n, |i, j| {
            let (dx, dy) = (data[i].0 - data[j].0, data[i].1 - data[j].1);
            let v = sf2 * (-(dx * dx + dy * dy) * inv_2l2).exp();
            if i == j { v + data[i].3 } else { v }
        });
        let chol = k.cholesky().ok_or(TerrainError::GpSolve { n })?;
        let r = DVector::from_fn(n, |i, _| {
            data[i].2 - (a + b * (data[i].0 - ox) + cc * (data[i].1 - oy))
        });
        let alpha = chol.solve(&r);
        let log_det: f64 = chol.l().diagonal().iter().map(|d| 2.0 * d.ln()).sum();
        Ok(-0.5 * r.dot(&alpha)
            - 0.5 * log_det
            - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln())
    }

    /// Pick the candidate length scale with the highest marginal likelihood, set it and refresh.
    /// Returns the chosen length scale.
    pub fn fit_length_scale(&mut self, candidates_m: &[f64]) -> Result<f64> {
        let mut best: Option<(f64, f64)> = None;
        for &l in candidates_m {
            let ll = self.log_marginal_likelihood(l)?;
            if best.is_none_or(|(_, b)| ll > b) {
                best = Some((l, ll));
            }
        }
        let (l, _) = best.ok_or(TerrainError::GridConfig {
            what: "length-scale candidates (none given)",
            value: 0.0,
        })?;
        self.config.length_scale_m = l;
        self.refresh()?;
        Ok(l)
    }

    fn valid_posterior(&self, row: usize, col: usize) -> Option<(f64, f64)> {
        let i = row * self.config.cols + col;
        (self.post_sigma[i] <= self.config.max_sigma_m)
            .then(|| (self.post_z[i], self.post_sigma[i]))
    }

    /// Terrain height `(z, sigma)` at world `(x, y)`: bilinear between cell centres, None
    /// outside the grid or where the map has no data (posterior sigma above `max_sigma_m`).
    /// Reflects the last [`Self::refresh`].
    pub fn height_at(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let cell = self.cell_of(x, y)?;
        let c = &self.config;
        let u = ((x - c.origin_x) / c.cell_m - 0.5).clamp(0.0, (c.cols - 1) as f64);
        let v = ((y - c.origin_y) / c.cell_m - 0.5).clamp(0.0, (c.rows - 1) as f64);
        let (c0, r0) = (u.floor() as usize, v.floor() as usize);
        let (c1, r1) = ((c0 + 1).min(c.cols - 1), (r0 + 1).min(c.rows - 1));
        let (fu, fv) = (u - c0 as f64, v - r0 as f64);
        let corners = [
            (r0, c0, (1.0 - fu) * (1.0 - fv)),
            (r0, c1, fu * (1.0 - fv)),
            (r1, c0, (1.0 - fu) * fv),
            (r1, c1, fu * fv),
        ];
        let mut z = 0.0;
        let mut s = 0.0;
        for (r, cc, w) in corners {
            match self.valid_posterior(r, cc) {
                Some((zi, si)) => {
                    z += w * zi;
                    s += w * si;
                }
                // At the edge of the data, fall back to the cell itself.
                None => return self.valid_posterior(cell.row, cell.col),
            }
        }
        Some((z, s))
    }

    /// Height from the map where it has data, else the flat prior `prior_z +- prior_sigma_m`.
    pub fn height_or_prior(&self, x: f64, y: f64) -> HeightSample {
        match self.height_at(x, y) {
            Some((z, sigma)) => HeightSample {
                z,
                sigma,
                source: HeightSource::Map,
            },
            None => HeightSample {
                z: self.config.prior_z,
                sigma: self.config.prior_sigma_m,
                source: HeightSource::Prior,
            },
        }
    }

    /// First intersection of a ray (world frame) with the terrain (map, else flat prior) within
    /// `max_range_m` along the ray: the replacement for a flat-floor intersection in localization.
    /// Returns the point and the height sample there; None when the ray does not reach the ground.
    pub fn intersect_ray(
        &self,
        origin: &Point3<f64>,
        direction: &Unit<Vector3<f64>>,
        max_range_m: f64,
    ) -> Result<Option<(Point3<f64>, HeightSample)>> {
        for v in origin.iter().chain(direction.iter()) {
            finite("ray", *v)?;
        }
        positive("max_range_m", max_range_m)?;
        let above = |t: f64| {
            let p = origin + direction.as_ref() * t;
            p.z - self.height_or_prior(p.x, p.y).z
        };
        if above(0.0) <= 0.0 {
            return Ok(None);
        }
        // Steps of half a cell horizontally, so no cell is skipped.
        let horizontal = direction.xy().norm() * max_range_m;
        let steps = ((horizontal / (0.5 * self.config.cell_m)).ceil() as usize).clamp(1, 200_000);
        let dt = max_range_m / steps as f64;
        let mut t0 = 0.0;
        for k in 1..=steps {
            let t1 = k as f64 * dt;
            if above(t1) <= 0.0 {
                let (mut lo, mut hi) = (t0, t1);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if above(mid) > 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                let p = origin + direction.as_ref() * hi;
                return Ok(Some((p, self.height_or_prior(p.x, p.y))));
            }
            t0 = t1;
        }
        Ok(None)
    }

    /// Serializable copy of the grid: settings, posterior and the raw cell data.
    pub fn snapshot(&self) -> GridSnapshot {
        let n = self.count.len();
        let mut z = Vec::with_capacity(n);
        let mut sigma = Vec::with_capacity(n);
        let mut data_z = Vec::with_capacity(n);
        let mut data_sigma = Vec::with_capacity(n);
        for i in 0..n {
            let ok = self.post_sigma[i] <= self.config.max_sigma_m;
            z.push(ok.then_some(self.post_z[i]));
            sigma.push(ok.then_some(self.post_sigma[i]));
            let has = self.count[i] > 0;
            data_z.push(has.then(|| self.sum_wz[i] / self.sum_w[i]));
            data_sigma.push(has.then(|| self.sum_w[i].recip().sqrt()));
        }
        GridSnapshot {
            config: self.config,
            z,
            sigma,
            count: self.count.clone(),
            data_z,
            data_sigma,
        }
    }

    /// Rebuild a grid from a snapshot (the cell data; the posterior is recomputed).
    pub fn from_snapshot(s: &GridSnapshot) -> Result<Self> {
        let mut g = Self::new(s.config)?;
        let expected = g.count.len();
        for (what, len) in [
            ("count", s.count.len()),
            ("data_z", s.data_z.len()),
            ("data_sigma", s.data_sigma.len()),
        ] {
            if len != expected {
                return Err(TerrainError::SnapshotShape {
                    what,
                    len,
                    expected,
                });
            }
        }
        for i in 0..expected {
            if let (Some(z), Some(sig)) = (s.data_z[i], s.data_sigma[i]) {
                finite("snapshot data_z", z)?;
                positive("snapshot data_sigma", sig)?;
                let w = 1.0 / (sig * sig);
                g.sum_w[i] = w;
                g.sum_wz[i] = w * z;
                g.count[i] = s.count[i].max(1);
            }
        }
        g.refresh()?;
        Ok(g)
    }

    /// Cells with map data as GeoJSON-style polygons in ENU metres (not WGS84: the export crate
    /// converts). Rings are closed and counter-clockwise.
    pub fn cells_geojson(&self) -> FeatureCollection {
        let c = &self.config;
        let mut features = Vec::new();
        for row in 0..c.rows {
            for col in 0..c.cols {
                let Some((z, sigma)) = self.valid_posterior(row, col) else {
                    continue;
                };
                let x0 = c.origin_x + col as f64 * c.cell_m;
                let y0 = c.origin_y + row as f64 * c.cell_m;
                let (x1, y1) = (x0 + c.cell_m, y0 + c.cell_m);
                features.push(Feature {
                    kind: "Feature".into(),
                    geometry: Polygon {
                        kind: "Polygon".into(),
                        coordinates: vec![vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]],
                    },
                    properties: CellProperties {
                        row,
                        col,
                        z,
                        sigma,
                        count: self.count[row * c.cols + col],
                    },
                });
            }
        }
        FeatureCollection {
            kind: "FeatureCollection".into(),
            features,
        }
    }
}

/// Serializable grid: settings, posterior per cell (None where prior-dominated) and raw data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridSnapshot {
    /// Grid shape and interpolation settings (origin, cell size, rows, cols, prior, kernel).
    pub config: GridConfig,
    /// Posterior elevation per cell, row-major from the south-west; None = no data.
    pub z: Vec<Option<f64>>,
    /// Posterior one-sigma per cell; None = no data.
    pub sigma: Vec<Option<f64>>,
    /// Number of measurements per cell.
    pub count: Vec<u32>,
    /// Inverse-variance mean of the cell's own measurements.
    pub data_z: Vec<Option<f64>>,
    /// One-sigma of `data_z`.
    pub data_sigma: Vec<Option<f64>>,
}

/// GeoJSON FeatureCollection of grid cells (coordinates in ENU metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureCollection {
    /// Always "FeatureCollection".
    #[serde(rename = "type")]
    pub kind: String,
    /// One feature per cell with data.
    pub features: Vec<Feature>,
}

/// One grid cell as a GeoJSON Feature.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    /// Always "Feature".
    #[serde(rename = "type")]
    pub kind: String,
    /// The cell square.
    pub geometry: Polygon,
    /// Cell values.
    pub properties: CellProperties,
}

/// GeoJSON Polygon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Polygon {
    /// Always "Polygon".
    #[serde(rename = "type")]
    pub kind: String,
    /// Rings of `[x, y]` positions (ENU metres); the first is the exterior.
    pub coordinates: Vec<Vec<[f64; 2]>>,
}

/// Properties of a cell feature.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellProperties {
    /// Row (0 = south).
    pub row: usize,
    /// Column (0 = west).
    pub col: usize,
    /// Posterior elevation, metres.
    pub z: f64,
    /// Posterior one-sigma, metres.
    pub sigma: f64,
    /// Measurements in this cell.
    pub count: u32,
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn grid() -> ElevationGrid {
        ElevationGrid::new(GridConfig::new(0.0, 0.0, 0.25, 40, 40)).unwrap()
    }

    #[test]
    fn inverse_variance_within_a_cell() {
        let mut g = grid();
        g.insert(1.1, 1.1, 0.30, 0.02).unwrap();
        g.insert(1.2, 1.15, 0.40, 0.04).unwrap();
        let (z, s, n) = g.cell_data(g.cell_of(1.1, 1.1).unwrap()).unwrap();
        // w = 2500, 625: z = (2500*0.3 + 625*0.4) / 3125 = 0.32.
        assert_relative_eq!(z, 0.32, epsilon = 1e-12);
        assert_relative_eq!(s, (1.0f64 / 3125.0).sqrt(), epsilon = 1e-12);
        assert_eq!(n, 2);
    }

    #[test]
    fn no_data_means_none_and_explicit_prior() {
        let mut g = grid();
        g.refresh().unwrap();
        assert_eq!(g.height_at(5.0, 5.0), None);
        let p = g.height_or_prior(5.0, 5.0);
        assert_eq!(p.source, HeightSource::Prior);
        assert_eq!(p.z, 0.0);
        assert_eq!(g.height_at(-1.0, 5.0), None);
        g.insert(5.1, 5.1, 0.5, 0.01).unwrap();
        g.refresh().unwrap();
        // At the data cell's centre: GP posterior of one noisy observation.
        let (z, s) = g.height_at(5.125, 5.125).unwrap();
        assert!((z - 0.5).abs() < 0.03, "z {z}");
        assert!(s < 0.03);
        // Far from the single marker the map says nothing.
        assert_eq!(g.height_at(9.5, 0.5), None);
    }

    /// The GP over all data cells at every cell, solved globally: what `refresh` approximates.
    fn exact_posterior(g: &ElevationGrid) -> Vec<(f64, f64)> {
        let c = g.config;
        let data = g.data();
        let (a, b, cc) = g.mean_surface(&data);
        let mean = |x: f64, y: f64| a + b * (x - c.origin_x) + cc * (y - c.origin_y);
        let sf2 = c.prior_sigma_m.powi(2);
        let kern = |dx: f64, dy: f64| {
            sf2 * (-(dx * dx + dy * dy) / (2.0 * c.length_scale_m.powi(2))).exp()
        };
        let n = data.len();
        let k = DMatrix::from_fn(n, n, |i, j| {
            kern(data[i].0 - data[j].0, data[i].1 - data[j].1)
                + if i == j { data[i].3 } else { 0.0 }
        });
        let chol = k.cholesky().unwrap();
        let alpha = chol.solve(&DVector::from_fn(n, |i, _| {
            data[i].2 - mean(data[i].0, data[i].1)
        }));
        let mut out = Vec::new();
        for row in 0..c.rows {
            for col in 0..c.cols {
                let (x, y) = g.cell_centre(CellIndex { row, col });
                let ks = DVector::from_fn(n, |j, _| kern(x - data[j].0, y - data[j].1));
                let v = chol.l().solve_lower_triangular(&ks).unwrap();
                out.push((
                    mean(x, y) + ks.dot(&alpha),
                    (sf2 - v.norm_squared()).max(0.0).sqrt(),
                ));
            }
        }
        out
    }

    #[test]
    fn tiled_refresh_matches_the_global_gp() {
        // Markers over a 30 x 30 m site: scattered, plus tight clusters (repeat sightings that
        // land in neighbouring cells), heights -0.3..0.6 m, sigma 2-10 cm.
        let mut g = ElevationGrid::new(GridConfig::new(0.0, 0.0, 0.5, 60, 60)).unwrap();
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..40 {
            let (x, y) = (1.0 + rnd() * 28.0, 1.0 + rnd() * 28.0);
            let z = -0.3 + 0.9 * rnd();
            for _ in 0..3 {
                g.insert(
                    x + rnd() - 0.5,
                    y + rnd() - 0.5,
                    z + 0.05 * rnd(),
                    0.02 + 0.08 * rnd(),
                )
                .unwrap();
            }
        }
        g.refresh().unwrap();
        let want = exact_posterior(&g);
        let (mut dz, mut ds) = (0.0f64, 0.0f64);
        for (i, &(z, s)) in want.iter().enumerate() {
            dz = dz.max((g.post_z[i] - z).abs());
            ds = ds.max((g.post_sigma[i] - s).abs());
        }
        eprintln!("max |dz| {dz:.2e} m, max |dsigma| {ds:.2e} m");
        assert!(
            dz < 1e-3 && ds < 1e-3,
            "max |dz| {dz:.2e} m, max |dsigma| {ds:.2e} m"
        );
    }

    #[test]
    fn gp_interpolates_between_markers_and_variance_grows() {
        let mut g = grid();
        g.config.mean = MeanSurface::Flat;
        g.insert(3.0, 5.0, 0.4, 0.01).unwrap();
        g.insert(4.5, 5.0, 0.4, 0.01).unwrap();
        g.refresh().unwrap();
        let (zm, sm) = g.height_at(3.75, 5.0).unwrap();
        let (zd, sd) = g.height_at(3.0, 5.0).unwrap();
        assert!(zm > 0.3 && zm < 0.45, "midpoint {zm}");
        assert!(
            sm > sd,
            "sigma between markers {sm} should exceed at a marker {sd}"
        );
        assert!((zd - 0.4).abs() < 0.02);
    }

    #[test]
    fn plane_mean_follows_a_slope() {
        let mut g = grid();
        for &(x, y) in &[(1.0, 1.0), (8.0, 1.0), (1.0, 8.0), (8.0, 8.0), (4.5, 4.5)] {
            g.insert(x, y, 0.1 * x, 0.01).unwrap();
        }
        g.config.max_sigma_m = 1.0;
        g.refresh().unwrap();
        let (z, _) = g.height_at(6.0, 3.0).unwrap();
        assert!((z - 0.6).abs() < 0.02, "z {z}");
    }

    #[test]
    fn ray_hits_raised_terrain_before_the_floor() {
        let mut g = grid();
        for x in [4.0, 4.5, 5.0, 5.5, 6.0] {
            for y in [4.0, 4.5, 5.0, 5.5, 6.0] {
                g.insert(x, y, 0.5, 0.01).unwrap();
            }
        }
        g.refresh().unwrap();
        let origin = Point3::new(0.0, 5.0, 1.0);
        let dir = Unit::new_normalize(Vector3::new(1.0, 0.0, -0.1));
        let (p, h) = g.intersect_ray(&origin, &dir, 20.0).unwrap().unwrap();
        assert_eq!(h.source, HeightSource::Map);
        // The ray descends to z = 0.5 at x = 5, inside the raised patch.
        assert!((p.z - 0.5).abs() < 0.02 && (p.x - 5.0).abs() < 0.2, "{p}");
        // A ray over empty terrain meets the flat prior floor at z = 0 (x = 10).
        let origin = Point3::new(0.0, 1.0, 1.0);
        let (p, h) = g.intersect_ray(&origin, &dir, 20.0).unwrap().unwrap();
        assert_eq!(h.source, HeightSource::Prior);
        assert_relative_eq!(p.x, 10.0, epsilon = 1e-6);
        // Looking up never hits.
        let up = Unit::new_normalize(Vector3::new(1.0, 0.0, 0.1));
        assert!(g.intersect_ray(&origin, &up, 20.0).unwrap().is_none());
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(ElevationGrid::new(GridConfig::new(0.0, 0.0, 0.0, 4, 4)).is_err());
        assert!(ElevationGrid::new(GridConfig::new(0.0, 0.0, 1.0, 0, 4)).is_err());
        assert!(ElevationGrid::new(GridConfig::new(f64::NAN, 0.0, 1.0, 4, 4)).is_err());
        let mut g = grid();
        assert!(g.insert(100.0, 1.0, 0.0, 0.1).is_err());
        assert!(g.insert(1.0, 1.0, f64::NAN, 0.1).is_err());
        assert!(g.insert(1.0, 1.0, 0.0, 0.0).is_err());
        assert!(!g.is_stale());
    }

    #[test]
    fn geojson_cells_are_closed_ccw_squares() {
        let mut g = grid();
        g.insert(2.0, 2.0, 0.2, 0.01).unwrap();
        g.refresh().unwrap();
        let fc = g.cells_geojson();
        assert!(!fc.features.is_empty());
        for f in &fc.features {
            let ring = &f.geometry.coordinates[0];
            assert_eq!(ring.first(), ring.last());
            let area2: f64 = ring
                .windows(2)
                .map(|w| w[0][0] * w[1][1] - w[1][0] * w[0][1])
                .sum();
            assert_relative_eq!(area2 / 2.0, 0.0625, epsilon = 1e-9);
        }
    }

    mod props {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(32))]
            #[test]
            fn snapshot_json_round_trip(pts in proptest::collection::vec(
                (0.0..10.0f64, 0.0..10.0f64, -1.0..1.0f64, 0.005..0.2f64), 0..12)) {
                let mut g = grid();
                for (x, y, z, s) in pts {
                    g.insert(x, y, z, s).unwrap();
                }
                g.refresh().unwrap();
                let snap = g.snapshot();
                let json = serde_json::to_string(&snap).unwrap();
                let back: GridSnapshot = serde_json::from_str(&json).unwrap();
                let g2 = ElevationGrid::from_snapshot(&back).unwrap();
                let snap2 = g2.snapshot();
                prop_assert_eq!(&snap.count, &snap2.count);
                for (a, b) in snap.z.iter().zip(&snap2.z) {
                    match (a, b) {
                        (Some(a), Some(b)) => prop_assert!((a - b).abs() < 1e-9),
                        (None, None) => {}
                        _ => prop_assert!(false, "validity differs"),
                    }
                }
            }

            #[test]
            fn queries_never_panic(x in proptest::num::f64::ANY, y in proptest::num::f64::ANY) {
                let mut g = grid();
                g.insert(5.0, 5.0, 0.3, 0.01).unwrap();
                g.refresh().unwrap();
                let h = g.height_or_prior(x, y);
                prop_assert!(h.z.is_finite() && h.sigma.is_finite());
            }
        }
    }
}
