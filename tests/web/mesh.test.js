// The crew UI on a mission shared by two base stations (docs/deployment.md): "north" runs the
// built-in demo's robots, "south" has none and is a Zenoh peer of north. South's crew sees
// north's victims, labelled with north's station number, with north's track as provenance, and
// a decision taken in south's browser reaches north's map.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, resolve, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import net from 'node:net';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const BIN = resolve(here, process.env.SARMAP_BIN || '../../target/debug/sarmap');
const CHROMIUM = process.env.CHROMIUM_PATH || '/usr/bin/chromium';
const WEB_ROOT = resolve(here, '../../web');
const tmp = mkdtempSync(join(tmpdir(), 'sarmap-web-mesh-'));
// Deadlines bound how long a failing test takes; they do not measure speed.
const WAIT_MS = 60000;

function freePort() {
  return new Promise((res, rej) => {
    const s = net.createServer();
    s.listen(0, '127.0.0.1', () => { const p = s.address().port; s.close(() => res(p)); });
    s.on('error', rej);
  });
}

const stations = {};
let browser = null;

async function startStation(name, number, demo, zport, connect) {
  const http = await freePort();
  const dir = join(tmp, name);
  const config = join(tmp, `${name}.toml`);
  writeFileSync(config, `mission = "demo"
origin = { lat_deg = 51.99, lon_deg = 4.375, alt_m = 43.0 }
${demo ? '[[robots]]\nid = "drone"\nkind = "drone"\n[[robots]]\nid = "ugv"\nkind = "ground"\n' : ''}
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:${zport}"]
connect = [${connect ? `"tcp/127.0.0.1:${connect}"` : ''}]
[http]
bind = "127.0.0.1:${http}"
web_root = "${WEB_ROOT}"
[store]
path = "${join(dir, 'mission.db')}"
[demo]
enabled = ${demo}
[station]
id = "${name}"
number = ${number}
heartbeat_ms = 300
sync_interval_ms = 1000
`);
  const child = spawn(BIN, ['serve', '--config', config], { stdio: ['ignore', 'pipe', 'pipe'] });
  let log = '';
  child.stdout.on('data', (d) => { log += d; });
  child.stderr.on('data', (d) => { log += d; });
  const base = `http://127.0.0.1:${http}`;
  const t0 = Date.now();
  for (;;) {
    if (child.exitCode !== null) throw new Error(`${name} exited ${child.exitCode}:\n${log}`);
    if (Date.now() - t0 > WAIT_MS) throw new Error(`${name} did not answer:\n${log}`);
    try {
      if ((await fetch(`${base}/healthz`)).ok) break;
    } catch { /* not up yet */ }
    await new Promise((r) => setTimeout(r, 200));
  }
  let token = null;
  while (!token) {
    try { token = readFileSync(join(dir, 'sarmap-operator.token'), 'utf8').trim(); } catch { await new Promise((r) => setTimeout(r, 100)); }
  }
  stations[name] = { child, base, token };
}

async function api(st, path) {
  const r = await fetch(`${st.base}/api/v1${path}`, { headers: { authorization: `Bearer ${st.token}` } });
  assert.ok(r.ok, `${path}: ${r.status}`);
  return r.json();
}

before(async () => {
  const zn = await freePort();
  const zs = await freePort();
  await startStation('north', 1, true, zn, null);
  await startStation('south', 2, false, zs, zn);
  browser = await chromium.launch({
    executablePath: CHROMIUM, headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking'],
  });
});

after(async () => {
  await browser?.close();
  for (const s of Object.values(stations)) {
    if (s.child.exitCode === null) {
      const done = new Promise((r) => s.child.once('exit', r));
      s.child.kill('SIGTERM');
      await done;
    }
  }
  rmSync(tmp, { recursive: true, force: true });
});

test("south's crew sees north's victims with their station and acts on them for both", async () => {
  const south = stations.south;
  const north = stations.north;
  const ctx = await browser.newContext({ viewport: { width: 1024, height: 768 } });
  ctx.setDefaultTimeout(WAIT_MS);
  const page = await ctx.newPage();
  const errors = [];
  page.on('pageerror', (e) => errors.push(e.message));
  await page.goto(`${south.base}/login#token=${south.token}`);
  await page.waitForURL(`${south.base}/`, { timeout: WAIT_MS });
  // North's victims arrive over the mesh; south fuses nothing itself.
  await page.waitForFunction(() => [...document.querySelectorAll('.vid')].some((e) => /^V1-\d+$/.test(e.textContent)), null, { timeout: WAIT_MS });
  const { victims } = await api(south, '/victims');
  const v = victims.find((x) => x.stations?.some((t) => t.station === 'north'));
  assert.ok(v, JSON.stringify(victims));
  assert.equal(Math.floor(v.id / 1e9), 1, 'north is station number 1');
  const label = `V1-${v.id % 1e9}`;
  // The map marker and the list both carry the station-qualified label.
  await page.waitForFunction((l) => [...document.querySelectorAll('svg .victim text')].some((t) => t.textContent.startsWith(l)), label, { timeout: WAIT_MS });
  // The list row carries the label too.
  await page.waitForFunction(([id, l]) => document.querySelector(`#list li[data-victim-id="${id}"] .vid`)?.textContent === l, [v.id, label], { timeout: WAIT_MS });
  await page.click(`#list li[data-victim-id="${v.id}"]`);
  const row = page.locator('#detinfo dd.stations');
  await row.waitFor({ timeout: WAIT_MS });
  assert.match(await row.textContent(), new RegExp(`north #${v.id % 1e9} \\(`));
  // A decision in south's browser, on north's victim, reaches north.
  await page.click('#detail button.confirm');
  const t0 = Date.now();
  for (;;) {
    const n = (await api(north, '/victims')).victims.find((x) => x.id === v.id);
    if (n?.status === 'confirmed') break;
    assert.ok(Date.now() - t0 < WAIT_MS, `north never saw south's confirm: ${JSON.stringify(n)}`);
    await new Promise((r) => setTimeout(r, 200));
  }
  const st = await api(north, '/stations');
  assert.deepEqual(st.stations.map((s) => s.station).sort(), ['north', 'south']);
  assert.equal(st.decisions, 1);
  await ctx.close();
  assert.deepEqual(errors, []);
});
