// Geodesy for the crew UI: the mission's local ENU frame (the server's own formulas, mirrored),
// the Web-Mercator tile grid of the base map, MGRS and UTM grid references, and distance and
// true bearing between two points. MGRS, UTM and Vincenty come from Chris Veness's `geodesy`
// library (npm `geodesy` 2.4.0, MIT, vendored in vendor/geodesy/: no internet at run time);
// only the ENU frame and the tile grid, which must match the server and the tile file exactly,
// are written here.

import { LatLon as UtmLatLon } from './vendor/geodesy/mgrs.js';
import VincentyLatLon from './vendor/geodesy/latlon-ellipsoidal-vincenty.js';

// WGS84, as crates/geometry/src/geodesy.rs.
const A = 6378137.0;
const F = 1 / 298.257223563;
const B = A * (1 - F);
const E2 = F * (2 - F);
const EP2 = E2 / (1 - E2);
const RAD = Math.PI / 180;

/** Geodetic (degrees, ellipsoidal height m) to ECEF (m): `geodetic_to_ecef` of the server. */
export function geodeticToEcef(latDeg, lonDeg, h) {
  const sl = Math.sin(latDeg * RAD), cl = Math.cos(latDeg * RAD);
  const so = Math.sin(lonDeg * RAD), co = Math.cos(lonDeg * RAD);
  const n = A / Math.sqrt(1 - E2 * sl * sl);
  return [(n + h) * cl * co, (n + h) * cl * so, (n * (1 - E2) + h) * sl];
}

/** ECEF (m) to geodetic: the server's `ecef_to_geodetic` (Bowring's iteration). */
export function ecefToGeodetic([x, y, z]) {
  const p = Math.hypot(x, y);
  const lon = Math.atan2(y, x);
  let beta = Math.atan2(z, (1 - F) * p);
  let lat = 0;
  for (let i = 0; i < 16; i++) {
    const sb = Math.sin(beta), cb = Math.cos(beta);
    const next = Math.atan2(z + EP2 * B * sb * sb * sb, p - E2 * A * cb * cb * cb);
    const done = Math.abs(next - lat) < 1e-15;
    lat = next;
    if (done) break;
    beta = Math.atan2((1 - F) * Math.sin(lat), Math.cos(lat));
  }
  const sl = Math.sin(lat), cl = Math.cos(lat);
  const h = p * cl + z * sl - A * Math.sqrt(1 - E2 * sl * sl);
  return { lat_deg: lat / RAD, lon_deg: lon / RAD, alt_m: h };
}

/**
 * The mission's ENU frame at `origin` ({lat_deg, lon_deg, alt_m}): the server's `EnuFrame`
 * (exact on the ellipsoid, no spherical approximation), so what the page converts lands where
 * the server puts victims.
 */
export function enuFrame(origin) {
  const sl = Math.sin(origin.lat_deg * RAD), cl = Math.cos(origin.lat_deg * RAD);
  const so = Math.sin(origin.lon_deg * RAD), co = Math.cos(origin.lon_deg * RAD);
  const o = geodeticToEcef(origin.lat_deg, origin.lon_deg, origin.alt_m);
  return {
    origin,
    /** Geodetic to ENU [e, n, u] metres; the height defaults to the origin's (z = 0 there). */
    toEnu(latDeg, lonDeg, h = origin.alt_m) {
      const p = geodeticToEcef(latDeg, lonDeg, h);
      const dx = p[0] - o[0], dy = p[1] - o[1], dz = p[2] - o[2];
      return [-so * dx + co * dy, -sl * co * dx - sl * so * dy + cl * dz, cl * co * dx + cl * so * dy + sl * dz];
    },
    /** ENU metres to geodetic {lat_deg, lon_deg, alt_m}. */
    toGeodetic(e, n, u = 0) {
      return ecefToGeodetic([
        o[0] - so * e - sl * co * n + cl * co * u,
        o[1] + co * e - sl * so * n + cl * so * u,
        o[2] + cl * n + sl * u,
      ]);
    },
  };
}

// ---------- Web-Mercator tile grid (EPSG:3857, XYZ rows: row 0 at the north edge) ----------

/** Longitude (degrees) of tile column `x` (fractional) at zoom `z`. */
export const tileLon = (x, z) => x / 2 ** z * 360 - 180;
/** Latitude (degrees) of tile row `y` (fractional, XYZ) at zoom `z`. */
export const tileLat = (y, z) => Math.atan(Math.sinh(Math.PI * (1 - 2 * y / 2 ** z))) / RAD;
/** Fractional tile column of longitude `lon` at zoom `z`. */
export const lonTile = (lon, z) => (lon + 180) / 360 * 2 ** z;
/** Fractional XYZ tile row of latitude `lat` at zoom `z`. */
export const latTile = (lat, z) => (1 - Math.log(Math.tan(Math.PI / 4 + lat * RAD / 2)) / Math.PI) / 2 * 2 ** z;

/**
 * The zoom level whose tile pixels are closest to the screen's pixels at `pxPerM` screen pixels
 * per metre (times the device pixel ratio), at latitude `latDeg`, clamped to [minz, maxz].
 * Assumes 256-pixel tiles (the MBTiles norm; 512-pixel tiles would look one level sharper).
 */
export function tileZoom(pxPerM, latDeg, minz, maxz, dpr = 1) {
  const m0 = 2 * Math.PI * A * Math.cos(latDeg * RAD) / 256; // metres per tile pixel at zoom 0
  const z = Math.round(Math.log2(m0 * pxPerM * dpr));
  return Math.max(minz, Math.min(maxz, z));
}

// ---------- grid references, distance, bearing ----------

/**
 * MGRS (1 m, `31U ET 94170 60257`) and UTM (`31 N 594171 5760258`) of a WGS84 position, or
 * null outside UTM's latitudes (80° S to 84° N). MGRS truncates to the metre, UTM rounds
 * (both as the standards say).
 */
export function gridRefs(latDeg, lonDeg) {
  try {
    const u = new UtmLatLon(latDeg, lonDeg).toUtm();
    return { mgrs: u.toMgrs().toString(10), utm: u.toString(0) };
  } catch {
    return null;
  }
}

/**
 * Distance (m, on the WGS84 ellipsoid: horizontal, heights ignored) and initial true bearing
 * (degrees clockwise from true north, [0, 360); null for the same point) from `a` to `b`
 * ({lat_deg, lon_deg}), by Vincenty's inverse formula.
 */
export function distanceBearing(a, b) {
  const p = new VincentyLatLon(a.lat_deg, a.lon_deg), q = new VincentyLatLon(b.lat_deg, b.lon_deg);
  const d = p.distanceTo(q);
  const br = d > 0 ? p.initialBearingTo(q) : NaN;
  return { distance_m: d, bearing_deg: Number.isFinite(br) ? ((br % 360) + 360) % 360 : null };
}
