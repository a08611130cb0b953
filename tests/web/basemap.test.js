// The crew UI's base map and grid references, end to end: the real `sarmap serve` with its demo
// mission, once without a tile file (the metre grid alone, no tile requested) and once with a
// real MBTiles file made for the test (tests/web/basemap_fixture.py, SQLite and a PNG tile at a
// known point), driven through headless Chromium. The tile's colours are read back from
// screenshots at the screen positions of known ENU points; MGRS and UTM are compared with the
// PyPI `mgrs` and `utm` packages; the copy button is read back from the clipboard.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn, execFileSync } from 'node:child_process';
import { mkdtempSync, mkdirSync, rmSync, readFileSync, writeFileSync, existsSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, resolve, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import { inflateSync } from 'node:zlib';
import net from 'node:net';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const BIN = resolve(here, process.env.SARMAP_BIN || '../../target/debug/sarmap');
const CHROMIUM = process.env.CHROMIUM_PATH || '/usr/bin/chromium';
const PYTHON = process.env.SARMAP_PYTHON || resolve(here, '../../.venv/bin/python');
const FIXTURE = join(here, 'basemap_fixture.py');
const WEB_ROOT = resolve(here, '../../web');
const ARTIFACTS = resolve(here, '../artifacts');
const tmp = mkdtempSync(join(tmpdir(), 'sarmap-basemap-'));
const DB = join(tmp, 'mission.db');
const CONFIG = join(tmp, 'sarmap.toml');
const TILES = join(tmp, 'test.mbtiles');
const ORIGIN = { lat: 51.99, lon: 4.375, alt: 43.0 };
// The point the tile marks: off the origin and off every grid line at the test's scale.
const P = { e: 23.3, n: 13.7 };
const WAIT_MS = 60000; // bounds a failing wait; measures nothing
const WAIT = { timeout: WAIT_MS };
writeFileSync(CONFIG, `mission = "basemap"
origin = { lat_deg = ${ORIGIN.lat}, lon_deg = ${ORIGIN.lon}, alt_m = ${ORIGIN.alt} }
[[robots]]
id = "drone"
kind = "drone"
[[robots]]
id = "ugv"
kind = "ground"
[demo]
enabled = true
`);

const py = (...args) => JSON.parse(execFileSync(PYTHON, [FIXTURE, ...args.map(String)], { encoding: 'utf8' }));
let fixture = null;

function freePort() {
  return new Promise((res, rej) => {
    const s = net.createServer();
    s.listen(0, '127.0.0.1', () => { const p = s.address().port; s.close(() => res(p)); });
    s.on('error', rej);
  });
}

let server = null, base = '', browser = null, operator = null;
async function startServer(extra = []) {
  const httpPort = await freePort(), zenohPort = await freePort();
  base = `http://127.0.0.1:${httpPort}`;
  server = spawn(BIN, ['serve', '--config', CONFIG, '--db', DB, '--http', `127.0.0.1:${httpPort}`,
    '--listen', `tcp/127.0.0.1:${zenohPort}`, '--web-root', WEB_ROOT, ...extra], { stdio: ['ignore', 'pipe', 'pipe'] });
  let log = '';
  server.stdout.on('data', (d) => { log += d; });
  server.stderr.on('data', (d) => { log += d; });
  for (const t0 = Date.now(); Date.now() - t0 < WAIT_MS;) {
    if (server.exitCode !== null) throw new Error(`sarmap serve exited ${server.exitCode}:\n${log}`);
    try {
      const r = await fetch(`${base}/healthz`);
      if (r.ok && existsSync(join(tmp, 'sarmap-operator.token'))) {
        operator = readFileSync(join(tmp, 'sarmap-operator.token'), 'utf8').trim();
        return;
      }
    } catch { /* not up yet */ }
    await new Promise((r) => setTimeout(r, 200));
  }
  throw new Error(`sarmap serve did not answer /healthz in ${WAIT_MS / 1000} s:\n${log}`);
}
async function stopServer() {
  if (!server || server.exitCode !== null) return;
  const done = new Promise((r) => server.once('exit', r));
  server.kill('SIGTERM');
  await done;
}

const pageErrors = [];
/** A signed-in operator page that logs every API request and answer. */
async function newPage() {
  const ctx = await browser.newContext({ viewport: { width: 1024, height: 768 }, deviceScaleFactor: 1 });
  ctx.setDefaultTimeout(WAIT_MS);
  await ctx.grantPermissions(['clipboard-read', 'clipboard-write', 'geolocation'], { origin: base });
  const page = await ctx.newPage();
  page.on('pageerror', (e) => pageErrors.push(`${e.message}\n${e.stack}`));
  page.requestsSeen = [];
  page.on('response', (r) => page.requestsSeen.push({ url: new URL(r.url()).pathname, status: r.status() }));
  page.on('requestfailed', (req) => page.requestsSeen.push({ url: new URL(req.url()).pathname, status: -1 }));
  await page.goto(`${base}/login#token=${operator}`);
  await page.waitForURL(`${base}/`, WAIT);
  await page.waitForSelector('#conn.on', WAIT);
  return page;
}
async function closePage(page) {
  await page.context().close();
  assert.deepEqual(pageErrors.splice(0), [], 'uncaught errors in the page');
}

/** The colour [r, g, b] of the one screen pixel at page coordinates (x, y), from a screenshot. */
async function pixel(page, x, y) {
  const png = await page.screenshot({ clip: { x: Math.round(x), y: Math.round(y), width: 1, height: 1 } });
  // One pixel, 8-bit RGB(A): after the filter byte the scanline is the pixel itself (every PNG
  // filter predicts 0 for the first pixel of the first row).
  const idat = [];
  let colourType = null;
  for (let o = 8; o < png.length;) {
    const len = png.readUInt32BE(o), type = png.toString('ascii', o + 4, o + 8);
    if (type === 'IHDR') { assert.equal(png[o + 16], 8, 'bit depth'); colourType = png[o + 17]; }
    if (type === 'IDAT') idat.push(png.subarray(o + 8, o + 8 + len));
    o += 12 + len;
  }
  assert.ok(colourType === 2 || colourType === 6, `colour type ${colourType}`);
  const raw = inflateSync(Buffer.concat(idat));
  return [raw[1], raw[2], raw[3]];
}
const near = (c, want, tol = 12) => c.every((v, i) => Math.abs(v - want[i]) <= tol);

/** Page coordinates of the ENU point (e, n), and whether it lies inside the map. */
function screenOf(page, e, n) {
  return page.evaluate(([x, y]) => {
    const r = document.getElementById('map').getBoundingClientRect();
    const [sx, sy] = window.__sarmap.worldToScreen(x, y);
    return { x: r.x + sx, y: r.y + sy, inside: sx > 0 && sy > 0 && sx < r.width && sy < r.height };
  }, [e, n]);
}
/** Centres the map on P at 3 px/m, terrain off (it would tint the tiles), and redraws. */
function viewP(page) {
  return page.evaluate(([e, n]) => {
    const s = window.__sarmap.state;
    s.view = { cx: e, cy: n, s: 3 }; s.showTerrain = false;
    window.__sarmap.render();
  }, [P.e, P.n]);
}

before(async () => {
  fixture = py('make', TILES, ORIGIN.lat, ORIGIN.lon, ORIGIN.alt, P.e, P.n);
  browser = await chromium.launch({
    executablePath: CHROMIUM, headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync'],
  });
});
after(async () => {
  await browser?.close();
  await stopServer();
  rmSync(tmp, { recursive: true, force: true });
});

test('without a tile file the metre grid is drawn and no tile is requested', async () => {
  await startServer();
  const page = await newPage();
  await page.waitForFunction(() => window.__sarmap.state.tilesKnown, null, WAIT);
  await viewP(page);
  assert.ok(await page.$$eval('#map g.grid line', (l) => l.length) >= 4, 'grid lines drawn');
  assert.equal(await page.$$eval('#map image[data-tile]', (l) => l.length), 0);
  assert.equal(await page.isHidden('#attrib'), true);
  // The page asked whether there is a base map (404: none) and asked for no tile.
  const seen = page.requestsSeen;
  assert.deepEqual(seen.filter((r) => r.url === '/api/v1/tiles.json').map((r) => r.status), [404]);
  assert.deepEqual(seen.filter((r) => r.url.startsWith('/api/v1/tiles/')), []);
  // (Other 404s are the API's ordinary answers, e.g. /api/v1/terrain before any marker.)
  // The map's background at P: no tile colour.
  const at = await screenOf(page, P.e, P.n);
  assert.ok(!near(await pixel(page, at.x, at.y), [0, 255, 255]));
  await closePage(page);
  await stopServer();
});

test('a tile from the MBTiles file lands under its coordinate at the right scale', async () => {
  await startServer(['--tiles', TILES]);
  const page = await newPage();
  await page.waitForFunction(() => window.__sarmap.state.tiles, null, WAIT);
  await viewP(page);
  const key = `${fixture.z}/${fixture.x}/${fixture.y}`;
  await page.waitForFunction((k) => {
    const img = document.querySelector(`#map image[data-tile="${k}"]`);
    return img && img.getBBox().width > 0;
  }, key, WAIT);
  // The tile is requested by its XYZ row and answered (the server flips it to the file's TMS row).
  for (const t0 = Date.now(); !page.requestsSeen.some((r) => r.url === `/api/v1/tiles/${key}`) && Date.now() - t0 < WAIT_MS;) {
    await new Promise((r) => setTimeout(r, 100));
  }
  assert.deepEqual(page.requestsSeen.filter((r) => r.url === `/api/v1/tiles/${key}`).map((r) => r.status), [200]);
  // Decoded and painted: wait for the cyan block to show at P (image decoding is asynchronous).
  const at = await screenOf(page, P.e, P.n);
  assert.ok(at.inside, 'P on the map');
  let c = null;
  for (const t0 = Date.now(); !(c && near(c, [0, 255, 255])) && Date.now() - t0 < WAIT_MS;) {
    c = await pixel(page, at.x, at.y);
    if (!near(c, [0, 255, 255])) await new Promise((r) => setTimeout(r, 200));
  }
  // The 9 px block is 3.3 m wide on the ground (0.37 m a tile pixel): cyan under P puts the tile
  // within about 1.6 m of where it belongs, from a tile 94 m wide.
  assert.ok(near(c, [0, 255, 255]), `pixel under P (${P.e}, ${P.n}) is ${c}, not the tile's cyan`);
  assert.equal(await page.evaluate(([x, y]) => document.elementsFromPoint(x, y).find((e) => e.matches('image[data-tile]'))?.dataset.tile, [at.x, at.y]), key);
  // 6 m east of P: off the block (4.5 px = 1.7 m half-width), on the tile's magenta.
  const east = await screenOf(page, P.e + 6, P.n);
  assert.ok(near(await pixel(page, east.x, east.y), [255, 0, 255]), '6 m east of P is the tile, not the block');
  // The tile's centre is magenta, and a point 5 m beyond its north-west corner is not tile.
  const centre = await screenOf(page, ...fixture.centre);
  assert.ok(centre.inside);
  assert.ok(near(await pixel(page, centre.x, centre.y), [255, 0, 255]), 'tile centre');
  const out = await screenOf(page, ...fixture.outside);
  assert.ok(out.inside, 'the point outside the tile is on the map');
  const oc = await pixel(page, out.x, out.y);
  assert.ok(!near(oc, [255, 0, 255]) && !near(oc, [0, 255, 255]), `outside the tile: ${oc}`);
  // The grid stays on top of the imagery, and the file's attribution is shown.
  assert.ok(await page.$$eval('#map g.grid line', (l) => l.length) >= 4);
  assert.equal(await page.textContent('#attrib'), 'test tile, not a map');
  assert.equal(await page.$eval('#map g.basemap', (g) => g.dataset.zoom), String(fixture.z));

  // The pointer over P: its MGRS is the `mgrs` package's for the position the page read, and
  // that position is P's within a pixel (0.33 m at this scale).
  await page.mouse.move(at.x, at.y);
  const ptr = await page.evaluate(() => ({ ...window.__sarmap.state.pointer, text: document.getElementById('cursortext').textContent }));
  const mPerDegLat = 111_250, mPerDegLon = 111_320 * Math.cos(ORIGIN.lat * Math.PI / 180);
  assert.ok(Math.hypot((ptr.ll[0] - fixture.lat) * mPerDegLat, (ptr.ll[1] - fixture.lon) * mPerDegLon) < 0.5, `pointer at ${ptr.ll}, P at ${fixture.lat}, ${fixture.lon}`);
  const pref = py('refs', ptr.ll[0], ptr.ll[1]);
  assert.equal(ptr.refs.mgrs.replace(/ /g, ''), pref.mgrs);
  assert.ok(ptr.text.includes(`MGRS ${ptr.refs.mgrs}`), ptr.text);
  mkdirSync(ARTIFACTS, { recursive: true });
  await page.screenshot({ path: join(ARTIFACTS, 'crew-ui-basemap.png') });
  await page.click('#cursorcopy');
  assert.equal(await page.evaluate(() => navigator.clipboard.readText()), ptr.refs.mgrs);
  await closePage(page);
});

test('every victim shows MGRS and UTM as the reference packages give them, a copy button, and range and bearing from a robot', async () => {
  // The previous test's server (with tiles) when it ran; grid references need no tiles.
  if (!server || server.exitCode !== null) await startServer();
  const page = await newPage();
  await page.waitForSelector('#list li .mgrs', WAIT);
  await page.click('#list li');
  await page.waitForSelector('#detail:not([hidden]) #detmgrs', WAIT);
  // The MGRS text with the position it was made from (one read: live pushes move the victim).
  // geodesy (the page's) and GeoTrans (the `mgrs` package's) agree to well under a millimetre;
  // at exactly a metre boundary either may truncate to the metre below, so a reading within
  // 2 mm of one is passed over for the next push's.
  let checked = null;
  for (const t0 = Date.now(); !checked && Date.now() - t0 < WAIT_MS;) {
    const shown = await page.evaluate(() => {
      const m = document.getElementById('detmgrs');
      return { mgrs: m.textContent, utm: document.getElementById('detutm').textContent, lat: Number(m.dataset.lat), lon: Number(m.dataset.lon) };
    });
    const want = py('refs', shown.lat, shown.lon);
    const frac = (v) => Math.abs(v - Math.round(v));
    if (frac(want.utm[0]) < 0.002 || frac(want.utm[1]) < 0.002) { await new Promise((r) => setTimeout(r, 300)); continue; }
    checked = { shown, want };
  }
  assert.ok(checked, 'a victim position away from a metre boundary');
  const { shown, want } = checked;
  assert.equal(shown.mgrs.replace(/ /g, ''), want.mgrs, `MGRS for ${shown.lat}, ${shown.lon}`);
  // UTM: zone, hemisphere, easting and northing rounded to the metre.
  const [zone, hemi, e, n] = shown.utm.split(' ');
  assert.equal(Number(zone), want.utm[2]);
  assert.equal(hemi, want.utm[3] >= 'N' ? 'N' : 'S');
  assert.ok(Math.abs(Number(e) - want.utm[0]) <= 0.5 + 0.002, `easting ${e} vs ${want.utm[0]}`);
  assert.ok(Math.abs(Number(n) - want.utm[1]) <= 0.5 + 0.002, `northing ${n} vs ${want.utm[1]}`);
  // The list row shows it too.
  assert.match(await page.textContent('#list li .mgrs'), /^\d{2}[C-X] [A-Z]{2} \d{5} \d{5}$/);

  await page.click('#copymgrs');
  const clip = await page.evaluate(() => navigator.clipboard.readText());
  assert.match(clip, /^31U [A-Z]{2} \d{5} \d{5}$/);
  assert.equal(await page.textContent('#copymgrs'), 'Copied');

  // Range and bearing from each robot: the ellipsoid's (Vincenty) against the plane of the
  // mission frame, which agree to centimetres and hundredths of a degree this close to the
  // origin (the frame's north is true north at the origin, 30 m away at most).
  const robots = (await page.$$eval('#fromrobot option', (o) => o.map((x) => x.value))).filter((x) => x !== '@device');
  assert.deepEqual([...robots].sort(), ['drone', 'ugv']);
  for (const r of robots) {
    await page.selectOption('#fromrobot', r);
    const got = await page.evaluate((rid) => {
      const s = window.__sarmap.state, v = s.detail.victim, rb = s.robots.find((x) => x.robot === rid);
      const d = document.getElementById('detrange');
      return { d: Number(d.dataset.distance), b: d.dataset.bearing === '' ? null : Number(d.dataset.bearing), text: d.textContent, v: v.position_enu, r: rb.position_enu };
    }, r);
    const de = got.v[0] - got.r[0], dn = got.v[1] - got.r[1];
    assert.ok(Math.abs(got.d - Math.hypot(de, dn)) < 0.02, `${r}: ${got.d} m vs plane ${Math.hypot(de, dn)}`);
    const plane = (Math.atan2(de, dn) * 180 / Math.PI + 360) % 360;
    const diff = Math.abs(((got.b - plane + 540) % 360) - 180);
    assert.ok(Math.hypot(de, dn) < 0.05 || diff < 0.1, `${r}: bearing ${got.b} vs plane ${plane}`);
    assert.match(got.text, /^\d+(\.\d)? m, bearing \d{3}° true$/);
  }

  // From this device: the browser's position (emulated at P, 23.3 m east and 13.7 m north of the
  // origin) to the victim, again against the mission frame's plane.
  await page.context().setGeolocation({ latitude: fixture.lat, longitude: fixture.lon, accuracy: 4 });
  await page.selectOption('#fromrobot', '@device');
  await page.waitForFunction(() => document.getElementById('detrange').dataset.distance !== '', null, WAIT);
  const dev = await page.evaluate(() => {
    const d = document.getElementById('detrange');
    return { d: Number(d.dataset.distance), b: Number(d.dataset.bearing), text: d.textContent, v: window.__sarmap.state.detail.victim.position_enu };
  });
  const de = dev.v[0] - P.e, dn = dev.v[1] - P.n;
  assert.ok(Math.abs(dev.d - Math.hypot(de, dn)) < 0.02, `device: ${dev.d} m vs plane ${Math.hypot(de, dn)}`);
  const plane = (Math.atan2(de, dn) * 180 / Math.PI + 360) % 360;
  assert.ok(Math.abs(((dev.b - plane + 540) % 360) - 180) < 0.1, `device: bearing ${dev.b} vs plane ${plane}`);
  assert.match(dev.text, /^\d+(\.\d)? m, bearing \d{3}° true \(device ±4 m\)$/);
  await page.screenshot({ path: join(ARTIFACTS, 'crew-ui-gridrefs.png') });
  await closePage(page);
});
