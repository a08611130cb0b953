// sarmap crew UI: plain ES module, SVG map, no external assets (works with no internet).
// World frame: local ENU metres (x east, y north). The SVG is drawn in screen pixels through a
// view transform (scale px/m, centre), recomputed on pan/zoom.

import { enuFrame, tileLon, tileLat, lonTile, latTile, tileZoom, gridRefs, distanceBearing } from './geo.js';

const API = '/api/v1';
const SVGNS = 'http://www.w3.org/2000/svg';
const STATUS_COLOR = { detected: '#e8590c', confirmed: '#c92a2a', rescued: '#2b8a3e', false_alarm: '#868e96' };
const STATUS_WORD = { detected: 'Detected', confirmed: 'Confirmed', rescued: 'Rescued', false_alarm: 'False alarm' };
const POSTURE_GLYPH = { standing: 'S', sitting: 'C', lying: 'L', unknown: '?' };
const TRAIL_MAX = 300;        // points kept per victim trail (bounded memory on long missions)
const TIMELINE_MAX = 2000;    // live snapshots kept for scrubbing without a server timeline
// COCO-17 limbs for the skeleton view.
const LIMBS = [[5,7],[7,9],[6,8],[8,10],[5,6],[5,11],[6,12],[11,12],[11,13],[13,15],[12,14],[14,16],[0,1],[0,2],[1,3],[2,4]];

const st = {
  mission: null, origin: null,
  frame: null,                   // the mission's ENU frame (geo.js), with a WGS84 origin
  tiles: null,                   // GET /api/v1/tiles.json: the base map, when the server has one
  tilesAsked: false, tilesKnown: false, // asked once; known: answered (a tile file or none)
  fromRobot: null,               // robot chosen for distance and bearing to the selected victim
  pointer: null,                 // {e, n, ll, refs}: the last map position under the pointer
  device: null, deviceError: null, deviceWatch: null, // this device's GPS fix, when asked for
  victims: [], robots: [], terrain: null, stamp: 0,
  trails: new Map(),             // id -> [[t, x, y]]
  selected: null, detail: null,
  view: { cx: 0, cy: 0, s: 20 }, fitted: false, showTerrain: true,
  live: true, timeline: [],      // [{stamp, victims, robots}]
  scrubbed: null, serverTimeline: null,
  ws: null, connected: false, retry: 0,
  // Typed but unsaved notes by victim id: live pushes rebuild the detail several times a second,
  // and a crew member's half-written note must survive them (and a click on another button).
  drafts: new Map(),
  // Crew actions go to the server one after another, in the order clicked, so a fast
  // "confirm, urgent, save note" cannot be applied out of order or answered with a stale victim.
  actions: Promise.resolve(),
  // Who is signed in ({name, role, via}); null until known. Writes are offered to operators only.
  who: null, authLost: false,
};
window.__sarmap = { state: st, worldToScreen, screenToWorld, render, lonlat, gridRefs };

const $ = (id) => document.getElementById(id);
const svg = $('map');
const esc = (s) => String(s ?? '').replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));
// A victim's label: `V3` on a single station; on a mission shared by several stations ids are
// number × 10⁹ + the station's own track id (docs/deployment.md), shown as `V<number>-<track>`.
const ID_STRIDE = 1e9;
const vlabel = (v) => (v.id >= ID_STRIDE ? `V${Math.floor(v.id / ID_STRIDE)}-${v.id % ID_STRIDE}` : `V${v.id}`);
// Which stations' tracks a victim joins (empty on a single station).
const stationsOf = (v) => (v.stations || []).map((t) => `${t.station} #${t.track} (${t.seen_by.join(', ')})`).join('; ');

// The transform uses the map size of the last draw, not the live one: when the layout changes
// (the header rewraps, the window turns) the drawing and its inverse stay consistent until the
// resize observer redraws, so a tap in between still finds the marker it hit.
let drawnSize = null;
function mapSize() {
  if (drawnSize) return drawnSize;
  const r = svg.getBoundingClientRect();
  return { width: r.width, height: r.height };
}
function worldToScreen(x, y) {
  const r = mapSize();
  return [r.width / 2 + (x - st.view.cx) * st.view.s, r.height / 2 - (y - st.view.cy) * st.view.s];
}
function screenToWorld(px, py) {
  const r = mapSize();
  return [st.view.cx + (px - r.width / 2) / st.view.s, st.view.cy - (py - r.height / 2) / st.view.s];
}
// [lat, lon] of an ENU point (at the origin's height unless `z` is given), through the
// server's own ENU frame (geo.js); null without a WGS84 origin.
function lonlat(x, y, z = 0) {
  if (!st.frame) return null;
  const g = st.frame.toGeodetic(x, y, z);
  return [g.lat_deg, g.lon_deg];
}
const fmtDeg = (ll) => `${ll[0].toFixed(6)}°, ${ll[1].toFixed(6)}°`;
const fmtM = (m) => (m < 1 ? m.toFixed(2) : m.toFixed(1));
const fmtTime = (ns) => ns ? new Date(ns / 1e6).toISOString().substring(11, 19) + 'Z' : '—';
function ago(ns) {
  if (!ns) return '—';
  const s = Math.max(0, (Date.now() * 1e6 - ns) / 1e9);
  return s < 90 ? `${s.toFixed(0)} s ago` : s < 5400 ? `${(s / 60).toFixed(0)} min ago` : `${(s / 3600).toFixed(1)} h ago`;
}
function el(tag, attrs, parent) {
  const e = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}
// 1-sigma ellipse of a row-major 2x2 covariance: semi-axes and angle (rad, ccw from east).
function ellipse(c) {
  const a = c[0], b = 0.5 * (c[1] + c[2]), d = c[3];
  const m = 0.5 * (a + d), r = Math.sqrt(0.25 * (a - d) ** 2 + b * b);
  return [Math.sqrt(Math.max(m + r, 0)), Math.sqrt(Math.max(m - r, 0)), 0.5 * Math.atan2(2 * b, a - d)];
}

// ---------- data ----------
function shownVictims() { return st.scrubbed ? st.scrubbed.victims : st.victims; }
function shownRobots() { return st.scrubbed ? st.scrubbed.robots : st.robots; }

function onVictims(snap) {
  st.victims = snap.victims || [];
  st.stamp = Math.max(st.stamp, snap.stamp_ns || 0);
  for (const v of st.victims) {
    const t = st.trails.get(v.id) || [];
    const last = t[t.length - 1];
    if (!last || last[0] !== v.last_seen_ns) t.push([v.last_seen_ns, v.position_enu[0], v.position_enu[1]]);
    if (t.length > TRAIL_MAX) t.splice(0, t.length - TRAIL_MAX);
    st.trails.set(v.id, t);
  }
  pushTimeline();
  if (!st.fitted && st.victims.length) { fit(); st.fitted = true; }
  if (st.selected != null && st.detail && !st.scrubbed) {
    const v = st.victims.find((x) => x.id === st.selected);
    if (v) st.detail.victim = v;
  }
  render();
}
function onRobots(snap) { st.robots = snap.robots || []; pushTimeline(); renderMap(); renderRobots(); }
function onTerrain(t) { st.terrain = t; terrainImage = null; renderMap(); }
function pushTimeline() {
  const stamp = st.stamp || Date.now() * 1e6;
  const last = st.timeline[st.timeline.length - 1];
  const entry = { stamp, victims: st.victims, robots: st.robots };
  if (last && last.stamp === stamp) st.timeline[st.timeline.length - 1] = entry; else st.timeline.push(entry);
  if (st.timeline.length > TIMELINE_MAX) st.timeline.splice(0, st.timeline.length - TIMELINE_MAX);
}

async function getJSON(path) {
  const r = await fetch(API + path, { cache: 'no-store' });
  if (r.status === 401) authLost((await r.json().catch(() => ({}))).error);
  if (!r.ok) throw new Error(`${path}: HTTP ${r.status}`);
  return r.json();
}

// ---------- crew access ----------
const isOperator = () => st.who?.role === 'operator';
const LOGIN_HINT = 'Open your login link again: `sarmap serve` prints it on the base station console, or the crew lead makes one with `sarmap token`.';
/** The session is missing or expired: say so and stop retrying (a retry cannot fix it). */
function authLost(why) {
  st.authLost = true; st.who = null;
  const m = $('authmsg');
  m.textContent = `Not signed in${why ? ` (${why})` : ''}. ${LOGIN_HINT}`;
  m.hidden = false;
  renderWho(); renderConn(); renderDetail();
}
function renderWho() {
  $('who').textContent = st.who ? `${st.who.name} · ${st.who.role}` : '';
  $('signout').hidden = st.who?.via !== 'cookie';
}
async function whoami() {
  try {
    const r = await fetch(`${API}/session`, { cache: 'no-store' });
    if (r.status === 401) { authLost((await r.json().catch(() => ({}))).error); return false; }
    if (!r.ok) return true; // the server is there but unwell: the socket's retries show it
    st.who = await r.json(); st.authLost = false; $('authmsg').hidden = true;
    renderWho(); renderDetail();
    return true;
  } catch { return true; } // unreachable (restarting): keep retrying
}
$('signout').onclick = async () => {
  try { await fetch(`${API}/session`, { method: 'DELETE' }); } finally { location.replace('/login?signed-out'); }
};

function connect() {
  const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
  const ws = new WebSocket(`${proto}//${location.host}${API}/live`);
  st.ws = ws;
  ws.onopen = () => { st.connected = true; st.retry = 0; renderConn(); loadMission(); };
  ws.onmessage = (ev) => {
    let m; try { m = JSON.parse(ev.data); } catch { return; }
    if (m.type === 'victims') onVictims(m.data);
    else if (m.type === 'robots') onRobots(m.data);
    else if (m.type === 'terrain') onTerrain(m.data);
  };
  ws.onclose = async () => {
    st.connected = false; renderConn();
    // A refused upgrade looks like any other close: ask who we are before retrying, and stop
    // when the session is gone (the message says what to do).
    if (!(await whoami())) return;
    // Back off up to 5 s: the base station may be restarting; crews should not have to reload.
    const delay = Math.min(5000, 300 * 2 ** st.retry++);
    setTimeout(connect, delay);
  };
  ws.onerror = () => ws.close();
}

async function loadMission() {
  try {
    const m = await getJSON('/mission');
    st.mission = m.mission; st.origin = m.origin || null;
    st.frame = st.origin ? enuFrame(st.origin) : null;
    if (st.origin && !st.tilesAsked) loadTiles();
    $('mission').textContent = m.mission + (st.origin ? ` · ${st.origin.lat_deg.toFixed(5)}, ${st.origin.lon_deg.toFixed(5)}` : ' · local frame');
  } catch { /* shown as disconnected by the socket */ }
  if (st.selected != null) loadDetail(st.selected);
}

// The base map's metadata, asked once per page: 404 means the server has no tile file, and the
// map keeps its metre grid alone (no tile is ever requested then).
async function loadTiles() {
  st.tilesAsked = true;
  try {
    const r = await fetch(`${API}/tiles.json`, { cache: 'no-store' });
    st.tiles = r.ok ? await r.json() : null;
    st.tilesKnown = true;
  } catch { st.tiles = null; st.tilesAsked = false; /* unreachable: asked again on reconnect */ }
  const a = $('attrib');
  a.textContent = st.tiles?.attribution || '';
  a.hidden = !st.tiles?.attribution;
  renderMap();
}

async function loadDetail(id) {
  try {
    const d = await getJSON(`/victims/${id}`);
    if (st.selected === id) { st.detail = d; renderDetail(); renderMap(); }
  } catch (e) { if (st.selected === id) { st.detail = null; renderDetail(e.message); } }
}

function act(id, body) {
  const msg = $('actmsg');
  if (msg) msg.textContent = 'sending…';
  // sendAction reports its own failures on the page; the catch keeps the queue going whatever.
  st.actions = st.actions.then(() => sendAction(id, body)).catch(() => {});
}
async function sendAction(id, body) {
  try {
    const r = await fetch(`${API}/victims/${id}/actions`, {
      method: 'POST', headers: { 'content-type': 'application/json' }, body: JSON.stringify({ author: 'crew-ui', ...body }),
    });
    if (!r.ok) {
      const e = (await r.json().catch(() => ({}))).error || `HTTP ${r.status}`;
      if (r.status === 401) authLost(e);
      throw new Error(e);
    }
    const v = await r.json();
    const i = st.victims.findIndex((x) => x.id === v.id);
    if (i >= 0) st.victims[i] = v;
    if (st.detail && st.detail.victim.id === v.id) st.detail.victim = v;
    if (body.action === 'note' && st.drafts.get(id) === body.text) st.drafts.delete(id);
    render();
    const m2 = $('actmsg'); if (m2) m2.textContent = 'recorded';
  } catch (e) { const m2 = $('actmsg'); if (m2) m2.textContent = `not recorded: ${e.message}`; }
}

// ---------- map ----------
let terrainImage = null;
function terrainDataUrl(t) {
  const c = document.createElement('canvas');
  c.width = t.cols; c.height = t.rows;
  const g = c.getContext('2d'), img = g.createImageData(t.cols, t.rows);
  const vals = t.elevation_m.filter((v) => v != null);
  if (!vals.length) return null;
  const lo = Math.min(...vals), hi = Math.max(...vals), span = Math.max(hi - lo, 1e-6);
  for (let r = 0; r < t.rows; r++) for (let col = 0; col < t.cols; col++) {
    const v = t.elevation_m[r * t.cols + col];
    const o = ((t.rows - 1 - r) * t.cols + col) * 4; // row 0 is south: flip for the image
    if (v == null) { img.data[o + 3] = 0; continue; }
    const k = (v - lo) / span; // green (low) to brown (high)
    img.data[o] = 120 + 100 * k; img.data[o + 1] = 170 - 60 * k; img.data[o + 2] = 90 - 40 * k; img.data[o + 3] = 150;
  }
  g.putImageData(img, 0, 0);
  return { url: c.toDataURL(), lo, hi };
}

// Base-map tiles: one <image> per tile, kept across redraws (live pushes redraw the map several
// times a second; a new element would fetch and decode its tile again and flicker).
const tileImages = new Map(); // "z/x/y" -> SVGImageElement, oldest first
const TILE_CACHE = 256, TILES_MAX = 200; // elements kept; most tiles drawn in one view
function drawTiles(W, H) {
  const t = st.tiles, f = st.frame;
  if (!t || !f) return;
  // The view's corners in WGS84: the tile range that covers them.
  const corners = [[0, 0], [W, 0], [0, H], [W, H]].map(([px, py]) => {
    const [x, y] = screenToWorld(px, py);
    return f.toGeodetic(x, y, 0);
  });
  const z = tileZoom(st.view.s, f.origin.lat_deg, t.minzoom, t.maxzoom, window.devicePixelRatio || 1);
  const [bw, bs, be, bn] = t.bounds;
  const lons = corners.map((c) => c.lon_deg), lats = corners.map((c) => c.lat_deg);
  const west = Math.max(Math.min(...lons), bw), east = Math.min(Math.max(...lons), be);
  const south = Math.max(Math.min(...lats), bs), north = Math.min(Math.max(...lats), bn);
  if (west >= east || south >= north) return; // the view is outside the tile file
  const n = 2 ** z, clamp = (v) => Math.max(0, Math.min(n - 1, v));
  const x0 = clamp(Math.floor(lonTile(west, z))), x1 = clamp(Math.floor(lonTile(east, z)));
  const y0 = clamp(Math.floor(latTile(north, z))), y1 = clamp(Math.floor(latTile(south, z)));
  // Zoomed out far below the file's least zoom: too many tiles to draw; the grid alone then.
  if ((x1 - x0 + 1) * (y1 - y0 + 1) > TILES_MAX) return;
  const layer = el('g', { class: 'basemap', 'data-zoom': z }, svg);
  const screen = (x, y) => { const e = f.toEnu(tileLat(y, z), tileLon(x, z)); return worldToScreen(e[0], e[1]); };
  for (let x = x0; x <= x1; x++) for (let y = y0; y <= y1; y++) {
    const key = `${z}/${x}/${y}`;
    let img = tileImages.get(key);
    if (img) tileImages.delete(key); // re-inserted below: most recently used last
    else img = el('image', { href: `${API}/tiles/${key}`, width: 256, height: 256, preserveAspectRatio: 'none', 'data-tile': key });
    tileImages.set(key, img);
    // The tile's north-west, north-east and south-west corners on screen fix an affine map of
    // its 256 px square: exact at the corners, and within a fraction of a tile pixel inside
    // (Mercator is nearly affine over one tile at the zoom chosen for the view).
    const [nwx, nwy] = screen(x, y), [nex, ney] = screen(x + 1, y), [swx, swy] = screen(x, y + 1);
    img.setAttribute('transform', `matrix(${(nex - nwx) / 256} ${(ney - nwy) / 256} ${(swx - nwx) / 256} ${(swy - nwy) / 256} ${nwx} ${nwy})`);
    layer.appendChild(img);
  }
  while (tileImages.size > TILE_CACHE) tileImages.delete(tileImages.keys().next().value);
}

function niceStep(pxPerM) {
  const target = 80 / pxPerM;
  const p = 10 ** Math.floor(Math.log10(target));
  for (const k of [1, 2, 5, 10]) if (k * p >= target) return k * p;
  return 10 * p;
}

function renderMap() {
  const r = svg.getBoundingClientRect();
  if (!r.width) return;
  drawnSize = { width: r.width, height: r.height };
  svg.replaceChildren();
  const W = r.width, H = r.height, s = st.view.s;
  const [x0, y1] = screenToWorld(0, 0), [x1, y0] = screenToWorld(W, H);
  drawTiles(W, H);
  // terrain
  if (st.showTerrain && st.terrain && st.terrain.cols > 0) {
    if (!terrainImage) terrainImage = terrainDataUrl(st.terrain);
    if (terrainImage) {
      const t = st.terrain;
      const [sx, sy] = worldToScreen(t.origin_enu[0], t.origin_enu[1] + t.rows * t.cell_m);
      el('image', { href: terrainImage.url, x: sx, y: sy, width: t.cols * t.cell_m * s, height: t.rows * t.cell_m * s, preserveAspectRatio: 'none', style: 'image-rendering: pixelated', class: 'terrain' }, svg);
    }
  }
  // grid (fainter over a base map, so the imagery shows through)
  const step = niceStep(s), g = el('g', { stroke: '#adb5bd', 'stroke-width': 1, 'stroke-opacity': st.tiles ? 0.55 : 1, class: 'grid' }, svg);
  for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
    const [px] = worldToScreen(x, 0);
    el('line', { x1: px, y1: 0, x2: px, y2: H, 'stroke-width': Math.abs(x) < 1e-9 ? 2.5 : 1, stroke: Math.abs(x) < 1e-9 ? '#495057' : '#ced4da' }, g);
    const t = el('text', { x: px + 3, y: 18, fill: '#495057', 'font-size': 13 }, svg); t.textContent = `${+x.toFixed(3)} m`;
  }
  for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
    const [, py] = worldToScreen(0, y);
    el('line', { x1: 0, y1: py, x2: W, y2: py, 'stroke-width': Math.abs(y) < 1e-9 ? 2.5 : 1, stroke: Math.abs(y) < 1e-9 ? '#495057' : '#ced4da' }, g);
    const t = el('text', { x: 70, y: py - 3, fill: '#495057', 'font-size': 13 }, svg); t.textContent = `${+y.toFixed(3)} m`;
  }
  // north arrow
  const na = el('g', { transform: `translate(${W - 34},${40})` }, svg);
  el('path', { d: 'M0,-22 L9,6 L0,0 L-9,6 Z', fill: '#212529' }, na);
  const nt = el('text', { x: 0, y: 22, 'text-anchor': 'middle', 'font-weight': 700, 'font-size': 15 }, na); nt.textContent = 'N';
  // trails
  const victims = shownVictims();
  for (const v of victims) {
    let pts = (st.trails.get(v.id) || []).map((p) => [p[1], p[2]]);
    if (st.selected === v.id && st.detail && st.detail.history && st.detail.history.length) pts = st.detail.history.map((h) => h.position_enu);
    if (pts.length < 2) continue;
    const d = pts.map((p, i) => { const [a, b] = worldToScreen(p[0], p[1]); return `${i ? 'L' : 'M'}${a.toFixed(1)},${b.toFixed(1)}`; }).join('');
    el('path', { d, fill: 'none', stroke: STATUS_COLOR[v.status] || '#000', 'stroke-width': st.selected === v.id ? 3 : 2, 'stroke-opacity': 0.55, 'stroke-dasharray': '4 3', class: 'trail' }, svg);
  }
  // robots: heading and an approximate camera footprint (sector ahead; the server does not
  // publish the projected footprint, so this is the camera's bearing, not its exact coverage)
  for (const rb of shownRobots()) {
    if (!rb.position_enu) continue;
    const [px, py] = worldToScreen(rb.position_enu[0], rb.position_enu[1]);
    const hd = rb.heading_deg ?? 0; // clockwise from north = screen rotation
    const gr = el('g', { transform: `translate(${px},${py}) rotate(${hd})`, class: 'robot', 'data-robot': rb.robot }, svg);
    const range = Math.max(3, Math.min(12, (rb.position_enu[2] || 1) * 1.5)) * s;
    const half = 30 * Math.PI / 180;
    el('path', { d: `M0,0 L${-range * Math.sin(half)},${-range * Math.cos(half)} A${range},${range} 0 0 1 ${range * Math.sin(half)},${-range * Math.cos(half)} Z`, fill: '#1c7ed6', 'fill-opacity': 0.07, stroke: '#1c7ed6', 'stroke-opacity': 0.35, 'stroke-dasharray': '6 4' }, gr);
    el('path', { d: 'M0,-16 L11,12 L0,6 L-11,12 Z', fill: '#1c7ed6', stroke: '#fff', 'stroke-width': 2 }, gr);
    const lt = el('text', { x: px + 16, y: py + 5, 'font-size': 15, 'font-weight': 700, fill: '#1864ab', stroke: '#fff', 'stroke-width': 4, 'paint-order': 'stroke' }, svg);
    lt.textContent = rb.robot;
  }
  // victims: 2-sigma ellipse (86 % in 2-D) and a marker with a posture glyph
  for (const v of victims) {
    const [px, py] = worldToScreen(v.position_enu[0], v.position_enu[1]);
    const [a, b, ang] = ellipse(v.covariance_xy);
    const col = STATUS_COLOR[v.status] || '#000';
    el('ellipse', { cx: px, cy: py, rx: Math.max(2 * a * s, 1), ry: Math.max(2 * b * s, 1), transform: `rotate(${-ang * 180 / Math.PI} ${px} ${py})`, fill: col, 'fill-opacity': 0.12, stroke: col, 'stroke-width': 1.5, class: 'ellipse' }, svg);
    const gv = el('g', { class: 'victim', 'data-id': v.id, 'data-x': v.position_enu[0], 'data-y': v.position_enu[1], 'data-status': v.status, style: 'cursor:pointer' }, svg);
    const sel = st.selected === v.id;
    if (sel) el('circle', { cx: px, cy: py, r: 24, fill: 'none', stroke: '#000', 'stroke-width': 4 }, gv);
    el('circle', { cx: px, cy: py, r: 16, fill: col, stroke: '#000', 'stroke-width': 2.5, class: 'marker' }, gv);
    const glyph = el('text', { x: px, y: py + 5.5, 'text-anchor': 'middle', 'font-size': 15, 'font-weight': 800, fill: '#fff' }, gv);
    glyph.textContent = v.posture ? POSTURE_GLYPH[v.posture.class] || '?' : (v.class === 'person' ? 'P' : '•');
    const lab = el('text', { x: px + 20, y: py - 12, 'font-size': 16, 'font-weight': 800, stroke: '#fff', 'stroke-width': 4, 'paint-order': 'stroke' }, gv);
    lab.textContent = vlabel(v) + (v.priority ? ` ${v.priority.toUpperCase()}` : '');
  }
  // scale bar
  const sb = el('g', { transform: `translate(70,${H - 60})` }, svg);
  el('rect', { x: 0, y: 0, width: step * s, height: 6, fill: '#212529' }, sb);
  const sbt = el('text', { x: 0, y: -4, 'font-size': 14, 'font-weight': 700 }, sb); sbt.textContent = `${+step.toFixed(3)} m`;
}

function fit() {
  const pts = [...shownVictims().map((v) => v.position_enu), ...shownRobots().filter((r) => r.position_enu).map((r) => r.position_enu)];
  if (!pts.length) return;
  const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  const r = svg.getBoundingClientRect();
  const w = Math.max(Math.max(...xs) - Math.min(...xs), 4), h = Math.max(Math.max(...ys) - Math.min(...ys), 4);
  st.view.cx = (Math.max(...xs) + Math.min(...xs)) / 2; st.view.cy = (Math.max(...ys) + Math.min(...ys)) / 2;
  st.view.s = Math.max(2, Math.min(200, 0.8 * Math.min(r.width / w, r.height / h)));
  renderMap();
}

function zoom(f, px, py) {
  const r = svg.getBoundingClientRect();
  px ??= r.width / 2; py ??= r.height / 2;
  const [wx, wy] = screenToWorld(px, py);
  st.view.s = Math.max(0.5, Math.min(500, st.view.s * f));
  // keep the point under the finger fixed
  st.view.cx = wx - (px - r.width / 2) / st.view.s; st.view.cy = wy + (py - r.height / 2) / st.view.s;
  renderMap();
}

// pan / pinch with pointer events (mouse, touch, pen)
const pointers = new Map();
let pinchDist = 0;
// A tap (press and release within a few pixels) selects the nearest victim marker under it. It is
// worked out from the pointer's position, not from click events on the marker elements: the
// pointer is captured for panning (so clicks go to the map) and live pushes redraw the markers.
let tap = null;
const TAP_SLOP_PX = 8, TAP_RADIUS_PX = 22;
function mapPoint(e) { const r = svg.getBoundingClientRect(); return [e.clientX - r.left, e.clientY - r.top]; }
function victimAt(px, py) {
  let best = null, bestD = TAP_RADIUS_PX;
  for (const v of shownVictims()) {
    const [sx, sy] = worldToScreen(v.position_enu[0], v.position_enu[1]);
    const d = Math.hypot(sx - px, sy - py);
    if (d <= bestD) { best = v; bestD = d; }
  }
  return best;
}
svg.addEventListener('pointerdown', (e) => {
  const at = mapPoint(e);
  svg.setPointerCapture(e.pointerId); pointers.set(e.pointerId, at);
  tap = pointers.size === 1 ? { id: e.pointerId, at } : null;
});
svg.addEventListener('pointerup', (e) => {
  if (!tap || tap.id !== e.pointerId) return;
  const [px, py] = mapPoint(e);
  const moved = Math.hypot(px - tap.at[0], py - tap.at[1]);
  tap = null;
  if (moved > TAP_SLOP_PX) return;
  const v = victimAt(px, py);
  if (v) select(v.id, false);
});
/** The readout under the map: ENU, lat/lon, MGRS and UTM of the map point at `mx, my`. */
function showPointer(mx, my) {
  const w = screenToWorld(mx, my), ll = lonlat(w[0], w[1]);
  const refs = ll ? gridRefs(ll[0], ll[1]) : null;
  st.pointer = { e: w[0], n: w[1], ll, refs };
  // One span per reference, each kept on one line when the readout wraps.
  const parts = [`E ${w[0].toFixed(1)} m  N ${w[1].toFixed(1)} m`];
  if (ll) parts.push(fmtDeg(ll));
  if (refs) parts.push(`MGRS ${refs.mgrs}`, `UTM ${refs.utm}`);
  $('cursortext').replaceChildren(...parts.flatMap((p, i) => {
    const sp = document.createElement('span'); sp.textContent = p;
    return i ? ['  ·  ', sp] : [sp];
  }));
  $('cursorcopy').hidden = !refs;
}
// A finger has no hover: a touch shows the readout where it lands.
svg.addEventListener('pointerdown', (e) => { const [mx, my] = mapPoint(e); showPointer(mx, my); });
svg.addEventListener('pointermove', (e) => {
  const [mx, my] = mapPoint(e);
  showPointer(mx, my);
  const p = pointers.get(e.pointerId);
  if (!p) return;
  if (pointers.size === 1) {
    st.view.cx -= (mx - p[0]) / st.view.s; st.view.cy += (my - p[1]) / st.view.s;
    pointers.set(e.pointerId, [mx, my]); renderMap();
  } else if (pointers.size === 2) {
    pointers.set(e.pointerId, [mx, my]);
    const [a, b] = [...pointers.values()];
    const d = Math.hypot(a[0] - b[0], a[1] - b[1]);
    if (pinchDist) zoom(d / pinchDist, (a[0] + b[0]) / 2, (a[1] + b[1]) / 2);
    pinchDist = d;
  }
});
const up = (e) => { pointers.delete(e.pointerId); if (pointers.size < 2) pinchDist = 0; };
svg.addEventListener('pointerup', up); svg.addEventListener('pointercancel', up);
svg.addEventListener('wheel', (e) => { e.preventDefault(); zoom(e.deltaY < 0 ? 1.2 : 1 / 1.2, e.offsetX, e.offsetY); }, { passive: false });
$('zin').onclick = () => zoom(1.5); $('zout').onclick = () => zoom(1 / 1.5); $('fit').onclick = fit;
$('cursorcopy').onclick = () => { if (st.pointer?.refs) copyText(st.pointer.refs.mgrs, $('cursorcopy')); };
$('terrainbtn').onclick = (e) => { st.showTerrain = !st.showTerrain; e.target.setAttribute('aria-pressed', st.showTerrain); renderMap(); };
new ResizeObserver(() => renderMap()).observe(svg);

// ---------- grid references ----------
/**
 * Puts `text` on the clipboard and says so on `button`. The Clipboard API needs a secure
 * context (https, or the base station's own localhost); on a plain-http LAN address the page
 * falls back to selecting the text in a hidden field and the browser's copy command.
 */
async function copyText(text, button) {
  let ok = false;
  try {
    if (navigator.clipboard && window.isSecureContext) { await navigator.clipboard.writeText(text); ok = true; }
  } catch { /* refused: try the fallback */ }
  if (!ok) {
    const ta = document.createElement('textarea');
    ta.value = text; ta.setAttribute('readonly', ''); ta.style.position = 'fixed'; ta.style.opacity = '0';
    document.body.appendChild(ta); ta.select();
    try { ok = document.execCommand('copy'); } catch { ok = false; }
    ta.remove();
  }
  const was = button.dataset.label || button.textContent;
  button.dataset.label = was;
  button.textContent = ok ? 'Copied' : 'Copy failed';
  clearTimeout(button.__t);
  button.__t = setTimeout(() => { button.textContent = was; }, 1500);
}
/** WGS84 {lat_deg, lon_deg} of a victim: the server's, else from its ENU position. */
function victimLL(v) {
  if (v.geodetic) return v.geodetic;
  const ll = lonlat(v.position_enu[0], v.position_enu[1], v.position_enu[2]);
  return ll && { lat_deg: ll[0], lon_deg: ll[1] };
}
/** Distance and bearing from robot `rb` to victim `v`: true bearing on the ellipsoid with an
 * origin, else grid bearing in the local frame (whose north is the frame's y axis). */
function fromRobot(rb, v) {
  if (!rb?.position_enu) return null;
  const vl = victimLL(v);
  if (st.frame && vl) {
    const g = st.frame.toGeodetic(...rb.position_enu);
    return { ...distanceBearing(g, vl), ref: 'true' };
  }
  const de = v.position_enu[0] - rb.position_enu[0], dn = v.position_enu[1] - rb.position_enu[1];
  const d = Math.hypot(de, dn);
  return { distance_m: d, bearing_deg: d > 0 ? ((Math.atan2(de, dn) * 180 / Math.PI) + 360) % 360 : null, ref: 'grid' };
}

// ---------- list and detail ----------
function select(id, centre = true) {
  st.selected = id;
  const v = shownVictims().find((x) => x.id === id);
  if (v && centre) { st.view.cx = v.position_enu[0]; st.view.cy = v.position_enu[1]; }
  st.detail = v ? { victim: v, history: [] } : null;
  render();
  loadDetail(id);
}

// Live pushes arrive several times a second. The list and the detail are updated in place
// (rows keyed by victim id, buttons and the note box kept) rather than rebuilt: a tap whose press
// lands before a redraw and whose release lands after it must still reach the row or button.
function renderList() {
  const ul = $('list');
  const order = { urgent: 0, priority: 1, routine: 2 };
  const vs = [...shownVictims()].sort((a, b) =>
    (a.status === 'false_alarm' || a.status === 'rescued') - (b.status === 'false_alarm' || b.status === 'rescued') ||
    (order[a.priority] ?? 3) - (order[b.priority] ?? 3) || a.id - b.id);
  const old = new Map([...ul.children].map((li) => [Number(li.dataset.victimId), li]));
  const rows = vs.map((v) => {
    let li = old.get(v.id);
    if (!li) {
      li = document.createElement('li');
      li.dataset.victimId = v.id;
      li.onclick = () => select(v.id);
    }
    li.dataset.status = v.status;
    li.style.borderLeftColor = STATUS_COLOR[v.status];
    li.classList.toggle('sel', st.selected === v.id);
    const posture = v.posture ? `${v.posture.class} ${(v.posture.confidence * 100).toFixed(0)}%` : v.class;
    const vl = victimLL(v), refs = vl && gridRefs(vl.lat_deg, vl.lon_deg);
    setHtml(li, `<span class="vid">${vlabel(v)}</span><span class="st" style="color:${STATUS_COLOR[v.status]}">${STATUS_WORD[v.status]}</span>` +
      `<span>${v.priority ? `<span class="badge ${v.priority}">${v.priority.toUpperCase()}</span>` : ''}</span>` +
      `<span class="meta">${esc(posture)} · ${refs ? `<span class="mgrs">${refs.mgrs}</span> · ` : ''}E ${v.position_enu[0].toFixed(1)} N ${v.position_enu[1].toFixed(1)} m · ±${fmtM(2 * ellipse(v.covariance_xy)[0])} m · ${ago(v.last_seen_ns)} · ${esc(v.seen_by.join(', '))} · score ${v.score.toFixed(2)}</span>`);
    return li;
  });
  // Reorder only when the order changed: moving a row is harmless to a tap, but pointless work.
  if (rows.length !== ul.children.length || rows.some((li, i) => ul.children[i] !== li)) ul.replaceChildren(...rows);
  const c = { detected: 0, confirmed: 0, rescued: 0, false_alarm: 0 };
  for (const v of shownVictims()) c[v.status]++;
  setHtml($('counts'), Object.entries(c).map(([k, n]) => `<span style="color:${k === 'false_alarm' ? '#ced4da' : '#fff'}"><i class="dot ${k}"></i>${n}</span>`).join(''));
}

/** Sets an element's markup only when it differs from what was last set there. */
function setHtml(node, html) {
  if (node.__html !== html) { node.innerHTML = html; node.__html = html; }
}

function skeletonSvg(sk) {
  const pts = sk.map((p) => p && [p.x, p.y]).filter(Boolean);
  if (pts.length < 2) return '<p>No skeleton.</p>';
  const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  const x0 = Math.min(...xs), y0 = Math.min(...ys), w = Math.max(Math.max(...xs) - x0, 1), h = Math.max(Math.max(...ys) - y0, 1);
  const k = Math.min(300 / w, 150 / h), ox = (320 - w * k) / 2, oy = (170 - h * k) / 2;
  const P = (p) => [ox + (p.x - x0) * k, oy + (p.y - y0) * k];
  let s = `<svg class="skel" viewBox="0 0 320 170" aria-label="Completed skeleton: filled points observed, hollow points completed">`;
  for (const [i, j] of LIMBS) {
    const a = sk[i], b = sk[j];
    if (!a || !b) continue;
    const [ax, ay] = P(a), [bx, by] = P(b);
    s += `<line x1="${ax}" y1="${ay}" x2="${bx}" y2="${by}" stroke="#343a40" stroke-width="3" ${a.observed && b.observed ? '' : 'stroke-dasharray="5 4"'}/>`;
  }
  sk.forEach((p, i) => {
    if (!p) return;
    const [x, y] = P(p);
    s += `<circle class="kp ${p.observed ? 'observed' : 'completed'}" data-kp="${i}" cx="${x}" cy="${y}" r="6" fill="${p.observed ? '#1c7ed6' : '#fff'}" stroke="#1c7ed6" stroke-width="3"/>`;
  });
  return s + '</svg><div style="font-size:14px">● observed ○ completed</div>';
}

const ACTIONS = [
  ['confirm', 'Confirm', { action: 'confirm' }, (v) => v.status === 'confirmed'],
  ['rescued', 'Rescued', { action: 'rescued' }, (v) => v.status === 'rescued'],
  ['false_alarm', 'False alarm', { action: 'false_alarm' }, (v) => v.status === 'false_alarm'],
  ['prio-urgent', 'URGENT', { action: 'priority', priority: 'urgent' }, (v) => v.priority === 'urgent'],
  ['prio-priority', 'PRIORITY', { action: 'priority', priority: 'priority' }, (v) => v.priority === 'priority'],
  ['prio-routine', 'ROUTINE', { action: 'priority', priority: 'routine' }, (v) => v.priority === 'routine'],
  ['reopen', 'Reopen', { action: 'reopen' }, () => false],
];

/** Builds the detail's fixed parts (header, buttons, note box) once per selected victim. */
function buildDetail(box, id) {
  box.innerHTML = `<h3><span id="dettitle"></span><button id="closedet" aria-label="Close">✕</button></h3>
    <dl id="detinfo"></dl>
    <dl id="detgrid">
      <dt>MGRS</dt><dd><span id="detmgrs" class="gridref"></span> <button id="copymgrs" class="copy">Copy</button></dd>
      <dt>UTM</dt><dd><span id="detutm" class="gridref"></span> <button id="copyutm" class="copy">Copy</button></dd>
      <dt><label for="fromrobot">From</label></dt><dd><select id="fromrobot"></select> <span id="detrange"></span></dd>
    </dl>
    <div class="actions">${ACTIONS.map(([cls, label]) => `<button class="${cls}">${label}</button>`).join('')}</div>
    <form class="notebox" id="noteform"><input id="note" placeholder="Note for the crew"><button>Save note</button></form>
    <div id="viewonly" class="viewonly" hidden>View only: crew actions need an operator sign-in.</div>
    <div id="actmsg" class="msg"></div>
    <div id="detskel"></div>`;
  box.dataset.victim = id;
  const buttons = box.querySelectorAll('.actions button');
  ACTIONS.forEach(([, , body], i) => { buttons[i].onclick = () => act(id, body); });
  $('note').oninput = (e) => { st.drafts.set(id, e.target.value); };
  $('copymgrs').onclick = () => copyText($('detmgrs').textContent, $('copymgrs'));
  $('copyutm').onclick = () => copyText($('detutm').textContent, $('copyutm'));
  $('fromrobot').onchange = (e) => { st.fromRobot = e.target.value; renderDetail(); };
  $('noteform').onsubmit = (e) => { e.preventDefault(); act(id, { action: 'note', text: $('note').value }); };
  $('closedet').onclick = () => { st.selected = null; st.detail = null; box.hidden = true; render(); };
}

function renderDetail(error) {
  const box = $('detail');
  const d = st.detail;
  if (!d) {
    box.hidden = st.selected == null;
    delete box.dataset.victim;
    if (error) box.innerHTML = `<p class="msg">${esc(error)}</p>`;
    return;
  }
  const v = d.victim;
  box.hidden = false;
  if (box.dataset.victim !== String(v.id)) buildDetail(box, v.id);
  const [a] = ellipse(v.covariance_xy);
  const ll = v.geodetic ? [v.geodetic.lat_deg, v.geodetic.lon_deg] : lonlat(v.position_enu[0], v.position_enu[1]);
  const ro = !!st.scrubbed || !isOperator();
  setHtml($('dettitle'), `${vlabel(v)} · <span style="color:${STATUS_COLOR[v.status]}">${STATUS_WORD[v.status]}</span>`);
  setHtml($('detinfo'), `
      <dt>Position</dt><dd>E ${v.position_enu[0].toFixed(2)} m, N ${v.position_enu[1].toFixed(2)} m (±${fmtM(2 * a)} m, 2σ)</dd>
      ${ll ? `<dt>Lat/Lon</dt><dd>${fmtDeg(ll)}</dd>` : ''}
      <dt>Class</dt><dd>${esc(v.class)}${v.posture ? ` · ${v.posture.class} (${(v.posture.confidence * 100).toFixed(0)}%)` : ''}</dd>
      <dt>Priority</dt><dd>${v.priority ? v.priority.toUpperCase() : '—'}</dd>
      <dt>Last seen</dt><dd>${fmtTime(v.last_seen_ns)} (${ago(v.last_seen_ns)})</dd>
      <dt>First seen</dt><dd>${fmtTime(v.first_seen_ns)}</dd>
      <dt>Seen by</dt><dd>${esc(v.seen_by.join(', '))} · ${v.observations} obs · score ${v.score.toFixed(2)}</dd>
      ${v.stations && v.stations.length ? `<dt>Stations</dt><dd class="stations">${esc(stationsOf(v))}</dd>` : ''}
      <dt>Track</dt><dd>${d.history ? d.history.length : 0} points${d.live === false ? ' · lost' : ''}</dd>
      ${v.note ? `<dt>Note</dt><dd>${esc(v.note)}</dd>` : ''}`);
  renderGridRefs(v);
  const buttons = box.querySelectorAll('.actions button');
  ACTIONS.forEach(([cls, , , current], i) => {
    const b = buttons[i];
    b.classList.toggle('current', current(v));
    b.disabled = ro;
    if (cls === 'reopen') b.hidden = v.status === 'detected';
  });
  // A viewer gets no write controls at all, an operator looking at the past gets them disabled.
  box.querySelector('.actions').hidden = !isOperator();
  $('noteform').hidden = !isOperator();
  $('viewonly').hidden = isOperator() || !st.who;
  const note = $('note');
  note.disabled = ro; $('noteform').querySelector('button').disabled = ro;
  // The unsaved draft if there is one, else the recorded note; never under the typing finger.
  const shown = st.drafts.has(v.id) ? st.drafts.get(v.id) : (v.note || '');
  if (document.activeElement !== note && note.value !== shown) note.value = shown;
  setHtml($('detskel'), v.skeleton ? skeletonSvg(v.skeleton) : '');
}

const DEVICE = '@device'; // the *From* menu's entry for this device's own position
/** Starts following this device's position (once per page); the detail redraws on each fix. */
function watchDevice() {
  if (st.deviceWatch != null) return;
  st.deviceWatch = navigator.geolocation.watchPosition((p) => {
    st.device = { lat_deg: p.coords.latitude, lon_deg: p.coords.longitude, accuracy_m: p.coords.accuracy };
    st.deviceError = null; renderDetail();
  }, (e) => { st.deviceError = `no device position: ${e.message || 'refused'}`; renderDetail(); },
  { enableHighAccuracy: true, maximumAge: 5000 });
}

/** The detail's MGRS, UTM and distance/bearing rows, updated in place (never rebuilt: a tap
 * on Copy or an open robot menu must survive the live redraws). */
function renderGridRefs(v) {
  const vl = victimLL(v), refs = vl && gridRefs(vl.lat_deg, vl.lon_deg);
  $('detgrid').hidden = false;
  $('detmgrs').textContent = refs ? refs.mgrs : '— (no WGS84 origin)';
  $('detutm').textContent = refs ? refs.utm : '—';
  if (vl) { $('detmgrs').dataset.lat = vl.lat_deg; $('detmgrs').dataset.lon = vl.lon_deg; }
  $('copymgrs').hidden = $('copyutm').hidden = !refs;
  const robots = shownRobots().filter((r) => r.position_enu);
  const sel = $('fromrobot');
  const ids = robots.map((r) => r.robot);
  // The crew's own position, where the browser can give it (a secure context with a location
  // source): the tablet's GPS, as its browser reports it (WGS84).
  if (st.frame && vl && 'geolocation' in navigator && window.isSecureContext) ids.push(DEVICE);
  if (!ids.includes(st.fromRobot)) st.fromRobot = v.seen_by.find((r) => ids.includes(r)) ?? ids[0] ?? null;
  const opts = ids.join('\n');
  if (sel.__opts !== opts) {
    sel.replaceChildren(...ids.map((id) => {
      const o = document.createElement('option'); o.value = id; o.textContent = id === DEVICE ? 'this device (GPS)' : id; return o;
    }));
    sel.__opts = opts;
  }
  if (st.fromRobot != null && sel.value !== st.fromRobot) sel.value = st.fromRobot;
  let r = null, none = 'no robot position';
  if (st.fromRobot === DEVICE) {
    watchDevice();
    if (st.device) r = { ...distanceBearing(st.device, vl), ref: 'true' };
    else none = st.deviceError || 'waiting for this device\'s position…';
  } else r = fromRobot(robots.find((x) => x.robot === st.fromRobot), v);
  $('detrange').textContent = !r ? none :
    `${r.distance_m < 100 ? r.distance_m.toFixed(1) : r.distance_m.toFixed(0)} m, bearing ` +
    (r.bearing_deg == null ? '—' : `${r.bearing_deg.toFixed(0).padStart(3, '0')}° ${r.ref}`) +
    (st.fromRobot === DEVICE && st.device ? ` (device ±${st.device.accuracy_m.toFixed(0)} m)` : '');
  $('detrange').dataset.distance = r ? r.distance_m : '';
  $('detrange').dataset.bearing = r?.bearing_deg ?? '';
}

/** Reasons of a per-reason count map as a tooltip: `late 3, no_pose 1`. */
function reasons(...maps) {
  const all = {};
  for (const m of maps) for (const [k, n] of Object.entries(m || {})) all[k] = (all[k] || 0) + n;
  return Object.entries(all).sort((a, b) => b[1] - a[1]).map(([k, n]) => `${k} ${n}`).join(', ');
}

/** The robot status table: what each robot sent and what the server did with it, so a crew sees
 * a robot whose messages are refused or shed (overload) without opening /metrics. Always live:
 * the counts are the server's now, not the timeline's. */
function renderRobots() {
  const body = $('robots').tBodies[0];
  const rows = [...st.robots].sort((a, b) => a.robot.localeCompare(b.robot)).map((r) => {
    const refused = (r.rejected || 0) + (r.dropped || 0);
    const stale = !r.last_seen_ns || Date.now() * 1e6 - r.last_seen_ns > 5e9;
    const pose = r.pose_source ? `${r.pose_source}${r.pose_quality && r.pose_quality !== 'good' ? ` (${r.pose_quality})` : ''}` : '—';
    const cls = [(refused || r.shed) ? 'warn' : '', stale ? 'stale' : ''].filter(Boolean).join(' ');
    return `<tr data-robot="${esc(r.robot)}" class="${cls}"><th scope="row">${esc(r.robot)} <small>${esc(r.kind)}</small></th>` +
      `<td data-field="pose">${esc(pose)}</td><td data-field="seen">${ago(r.last_seen_ns)}</td>` +
      `<td data-field="accepted">${r.accepted || 0}</td>` +
      `<td data-field="refused" title="${esc(reasons(r.rejected_by_reason, r.dropped_by_reason))}">${refused}</td>` +
      `<td data-field="shed" title="${esc(reasons(r.shed_by_reason))}">${r.shed || 0}</td></tr>`;
  });
  setHtml(body, rows.join(''));
}

function renderConn() {
  const c = $('conn');
  c.className = 'conn ' + (st.connected ? 'on' : 'off');
  c.textContent = st.connected ? 'LIVE LINK' : st.authLost ? 'NOT SIGNED IN' : 'NO LINK — retrying';
}

function render() {
  renderList();
  renderDetail();
  renderMap();
}

// ---------- timeline ----------
// Scrubbing uses the server's GET /api/v1/timeline?at=<stamp_ns> (the map rebuilt from the record)
// when it exists, else the snapshots this page has received since it opened.
async function scrubTo(frac) {
  const tl = st.timeline;
  if (!tl.length) return;
  let t0 = tl[0].stamp, t1 = tl[tl.length - 1].stamp;
  if (st.serverTimeline) { t0 = Math.min(t0, st.serverTimeline.start_ns); t1 = Math.max(t1, st.serverTimeline.end_ns); }
  const at = Math.round(t0 + frac * (t1 - t0));
  $('scrubtime').textContent = fmtTime(at);
  if (st.serverTimeline !== false) {
    try {
      const m = await getJSON(`/timeline?at=${at}`);
      st.scrubbed = { stamp: at, victims: m.victims?.victims ?? m.victims ?? [], robots: m.robots?.robots ?? [] };
      render(); return;
    } catch { st.serverTimeline = false; }
  }
  let best = tl[0];
  for (const e of tl) if (e.stamp <= at) best = e;
  st.scrubbed = { stamp: best.stamp, victims: best.victims, robots: best.robots };
  render();
}
function goLive() {
  st.scrubbed = null; $('scrub').value = 1000; $('scrubtime').textContent = 'live';
  $('livebtn').classList.add('on'); $('livebtn').setAttribute('aria-pressed', 'true'); render();
}
$('scrub').addEventListener('input', (e) => {
  const f = e.target.value / 1000;
  if (f >= 1) { goLive(); return; }
  $('livebtn').classList.remove('on'); $('livebtn').setAttribute('aria-pressed', 'false');
  scrubTo(f);
});
$('livebtn').onclick = goLive;
getJSON('/timeline').then((t) => { st.serverTimeline = t; }).catch(() => { st.serverTimeline = false; });

setInterval(() => { if (!st.scrubbed) renderList(); }, 5000); // keep "last seen" ages fresh
renderConn();
whoami().then((ok) => {
  if (!ok) return;
  // First paint over HTTP (the socket sends the same snapshots once it is up).
  Promise.allSettled([getJSON('/victims').then(onVictims), getJSON('/robots').then(onRobots), getJSON('/terrain').then(onTerrain)]);
  loadMission();
  connect();
});
