// End-to-end tests of the crew UI: the real `sarmap serve` binary with its built-in demo mission,
// driven through headless Chromium (Debian's package) with playwright-core.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { mkdtempSync, mkdirSync, rmSync, readFileSync, writeFileSync } from 'node:fs';
import { createHash, randomBytes } from 'node:crypto';
import { tmpdir } from 'node:os';
import { join, resolve, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import net from 'node:net';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const BIN = resolve(here, process.env.SARMAP_BIN || '../../target/debug/sarmap');
const CHROMIUM = process.env.CHROMIUM_PATH || '/usr/bin/chromium';
const WEB_ROOT = resolve(here, '../../web');
const ARTIFACTS = resolve(here, '../artifacts');
const tmp = mkdtempSync(join(tmpdir(), 'sarmap-web-'));
const DB = join(tmp, 'mission.db');
const CONFIG = join(tmp, 'sarmap.toml');
// A viewer token, admitted by its digest as `sarmap token` would configure it.
const VIEWER = randomBytes(32).toString('base64url');
// The embedded demo's mission (robots, origin, demo on), plus the viewer.
writeFileSync(CONFIG, `mission = "demo"
origin = { lat_deg = 51.99, lon_deg = 4.375, alt_m = 43.0 }
[[robots]]
id = "drone"
kind = "drone"
[[robots]]
id = "ugv"
kind = "ground"
[demo]
enabled = true
[[auth.tokens]]
name = "medic-1"
role = "viewer"
sha256 = "${createHash('sha256').update(VIEWER).digest('hex')}"
`);
// The operator token: from the login link the first start prints.
let OPERATOR = null;

function freePort() {
  return new Promise((res, rej) => {
    const s = net.createServer();
    s.listen(0, '127.0.0.1', () => { const p = s.address().port; s.close(() => res(p)); });
    s.on('error', rej);
  });
}

let server = null, httpPort = 0, zenohPort = 0, browser = null, base = '';
// Deadlines for conditions, far beyond what a loaded machine needs: they bound how long a failing
// test takes, they do not measure speed.
const WAIT_MS = 60000;
const WAIT = { timeout: WAIT_MS };

async function startServer() {
  server = spawn(BIN, ['serve', '--config', CONFIG, '--db', DB, '--http', `127.0.0.1:${httpPort}`,
    '--listen', `tcp/127.0.0.1:${zenohPort}`, '--web-root', WEB_ROOT], { stdio: ['ignore', 'pipe', 'pipe'] });
  let log = '', out = '';
  server.stdout.on('data', (d) => { log += d; out += d; });
  server.stderr.on('data', (d) => { log += d; });
  const t0 = Date.now();
  while (Date.now() - t0 < WAIT_MS) {
    if (server.exitCode !== null) throw new Error(`sarmap serve exited ${server.exitCode}:\n${log}`);
    try {
      const r = await fetch(`${base}/healthz`);
      // The console line comes right after the listener is up: wait for it too.
      if (r.ok && /login#token=|Operator token kept in/.test(out)) {
        const link = /^\s+http:\/\/\S+\/login#token=([A-Za-z0-9_-]{43})$/m.exec(out);
        if (link) OPERATOR = link[1];
        else if (!OPERATOR) OPERATOR = readFileSync(join(tmp, 'sarmap-operator.token'), 'utf8').trim();
        return;
      }
    } catch { /* not up yet */ }
    await new Promise((r) => setTimeout(r, 200));
  }
  throw new Error(`sarmap serve did not answer /healthz in ${WAIT_MS / 1000} s:\n${log}`);
}
async function stopServer(signal = 'SIGKILL') {
  if (!server || server.exitCode !== null) return;
  const done = new Promise((r) => server.once('exit', r));
  server.kill(signal);
  await done;
}
async function api(path) {
  const r = await fetch(`${base}/api/v1${path}`, { headers: { authorization: `Bearer ${OPERATOR}` } });
  assert.ok(r.ok, `${path}: ${r.status}`); return r.json();
}
// Uncaught errors in the page fail the test that opened it (see closePages).
const pageErrors = [];
async function closePages(...pages) {
  for (const p of pages) await p.context().close();
  assert.deepEqual(pageErrors.splice(0), [], 'uncaught errors in the page');
}
/** A page signed in through the login link with `token` (the operator's by default); `null`: none. */
async function newPage(token = OPERATOR) {
  const ctx = await browser.newContext({ viewport: { width: 1024, height: 768 } }); // tablet, landscape
  ctx.setDefaultTimeout(WAIT_MS);
  const page = await ctx.newPage();
  page.on('pageerror', (e) => pageErrors.push(`${e.message}\n${e.stack}`));
  if (token === null) { await page.goto(base + '/'); return page; }
  await page.goto(`${base}/login#token=${token}`);
  await page.waitForURL(`${base}/`, WAIT);
  await page.waitForSelector('#who:not(:empty)', WAIT);
  return page;
}

before(async () => {
  httpPort = await freePort(); zenohPort = await freePort();
  base = `http://127.0.0.1:${httpPort}`;
  await startServer();
  browser = await chromium.launch({
    executablePath: CHROMIUM, headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync'],
    // playwright-core refuses --user-data-dir with launch(); it gives each launch a fresh
    // temporary profile itself, which is what the flag was for.
  });
});
after(async () => {
  await browser?.close();
  await stopServer('SIGTERM');
  rmSync(tmp, { recursive: true, force: true });
});

test('victims from the simulated stream appear on the map where the API puts them', async () => {
  const page = await newPage();
  await page.waitForSelector('#conn.on', WAIT);
  await page.waitForSelector('g.victim', WAIT);
  // Each marker's screen position, inverted through the page's view transform, must match the
  // position the page was given (transform check, 1 cm) and, read back to back with the API,
  // lie within 0.5 m of where the API puts the victim (targets move ~0.6 m/s in the demo: the
  // page lags the API by a push interval and, on a loaded machine, more; tries go on until one
  // reading agrees or the deadline passes, never for a fixed count).
  // Queried inside the page function, in one task: with $$eval a live push can redraw the map
  // between the query and the function, and detached markers measure as zero-size boxes at 0,0.
  const readMarkers = () => page.evaluate(() => [...document.querySelectorAll('g.victim')].map((g) => {
    const c = g.querySelector('circle.marker').getBoundingClientRect();
    const m = document.getElementById('map').getBoundingClientRect();
    const [x, y] = window.__sarmap.screenToWorld(c.x + c.width / 2 - m.x, c.y + c.height / 2 - m.y);
    return { id: Number(g.dataset.id), x, y, dx: Number(g.dataset.x), dy: Number(g.dataset.y) };
  }));
  let onScreen = [], worst = Infinity, detail = '';
  for (const t0 = Date.now(); worst >= 0.5 && Date.now() - t0 < WAIT_MS;) {
    const apiVictims = (await api('/victims')).victims;
    onScreen = await readMarkers();
    assert.ok(apiVictims.length > 0);
    worst = 0; let matched = 0;
    for (const s of onScreen) {
      assert.ok(Math.hypot(s.x - s.dx, s.y - s.dy) < 0.01, `victim ${s.id}: marker drawn away from its data`);
      const v = apiVictims.find((a) => a.id === s.id);
      if (!v) { worst = Infinity; detail = `victim ${s.id} not in the API`; continue; }
      matched++;
      const d = Math.hypot(s.x - v.position_enu[0], s.y - v.position_enu[1]);
      if (d > worst) { worst = d; detail = `victim ${s.id}: marker ${s.x.toFixed(2)},${s.y.toFixed(2)} vs API ${v.position_enu} (${d.toFixed(2)} m)`; }
    }
    if (!matched) worst = Infinity;
    if (worst >= 0.5) await new Promise((r) => setTimeout(r, 250));
  }
  assert.ok(worst < 0.5, detail);
  // The list shows one row per victim.
  const rows = await page.$$eval('#list li', (l) => l.length);
  assert.equal(rows, onScreen.length);
  mkdirSync(ARTIFACTS, { recursive: true });
  await page.click('#list li');
  await page.waitForSelector('#detail:not([hidden]) .actions');
  await page.screenshot({ path: join(ARTIFACTS, 'crew-ui.png') });
  await closePages(page);
});

test('the robot table shows what each robot sent and what the server refused or shed', async () => {
  const page = await newPage();
  await page.waitForSelector('#robots tbody tr[data-robot="drone"]', WAIT);
  await page.waitForSelector('#robots tbody tr[data-robot="ugv"]', WAIT);
  const read = () => page.evaluate(() => Object.fromEntries([...document.querySelectorAll('#robots tbody tr')].map((tr) => [
    tr.dataset.robot, Object.fromEntries([...tr.querySelectorAll('td[data-field]')].map((td) => [td.dataset.field, td.textContent])),
  ])));
  const counts = (r) => ({ accepted: r.accepted, refused: r.rejected + r.dropped, shed: r.shed });
  // The counts only grow: the page's must lie between the API's read before it and after it
  // (tries go on until a page update falls between two reads, never for a fixed count).
  let ok = false, detail = '';
  for (const t0 = Date.now(); !ok && Date.now() - t0 < WAIT_MS;) {
    const before = Object.fromEntries((await api('/robots')).robots.map((r) => [r.robot, counts(r)]));
    await new Promise((r) => setTimeout(r, 300));
    const shown = await read();
    const after = Object.fromEntries((await api('/robots')).robots.map((r) => [r.robot, counts(r)]));
    ok = true;
    for (const id of ['drone', 'ugv']) {
      for (const k of ['accepted', 'refused', 'shed']) {
        const v = Number(shown[id][k]);
        if (!(before[id][k] <= v && v <= after[id][k])) { ok = false; detail = `${id} ${k}: page ${v}, API ${before[id][k]}..${after[id][k]}`; }
      }
      if (!(after[id].accepted > 0)) { ok = false; detail = `${id}: nothing accepted yet`; }
    }
  }
  assert.ok(ok, detail);
  // The pose source the robot reported, and a recent last-seen time.
  const shown = await read();
  const robots = (await api('/robots')).robots;
  for (const id of ['drone', 'ugv']) {
    const r = robots.find((x) => x.robot === id);
    assert.ok(shown[id].pose.startsWith(r.pose_source), `${id}: ${shown[id].pose} vs ${r.pose_source}`);
    assert.match(shown[id].seen, /^\d+ s ago$/);
  }
  await closePages(page);
});

test('a crew action in one browser shows in another and survives a server restart', async () => {
  const a = await newPage(), b = await newPage();
  await a.waitForSelector('#list li', WAIT);
  await b.waitForSelector('#list li', WAIT);
  const id = Number(await a.$eval('#list li', (li) => li.dataset.victimId));
  await a.click(`#list li[data-victim-id="${id}"]`);
  await a.click('#detail button.confirm');
  await a.click('#detail button.prio-urgent');
  await a.fill('#note', 'two people, one trapped');
  // Live pushes rebuild the detail several times a second whenever the note box is not focused
  // (as when the crew member reaches for Save): the typed text must survive one.
  await a.$eval('#note', (el) => el.blur());
  const stamp0 = await a.evaluate(() => window.__sarmap.state.stamp);
  await a.waitForFunction((s) => window.__sarmap.state.stamp > s, stamp0, WAIT);
  assert.equal(await a.inputValue('#note'), 'two people, one trapped');
  await a.click('#noteform button');
  await b.waitForSelector(`#list li[data-victim-id="${id}"][data-status="confirmed"]`, WAIT);
  await b.waitForFunction((vid) => document.querySelector(`#list li[data-victim-id="${vid}"] .badge.urgent`), id, WAIT);
  await b.click(`#list li[data-victim-id="${id}"]`);
  await b.waitForFunction((t) => [...document.querySelectorAll('#detail dd')].some((d) => d.textContent === t),
    'two people, one trapped', WAIT);
  const v = (await api(`/victims/${id}`)).victim;
  assert.equal(v.status, 'confirmed');
  assert.equal(v.priority, 'urgent');
  assert.equal(v.note, 'two people, one trapped');

  await stopServer('SIGKILL');
  await b.waitForSelector('#conn.off', WAIT);
  await startServer();
  await b.waitForSelector('#conn.on', WAIT); // reconnects by itself
  await b.reload();
  await b.waitForSelector(`#list li[data-victim-id="${id}"][data-status="confirmed"]`, WAIT);
  const after = (await api(`/victims/${id}`)).victim;
  assert.equal(after.status, 'confirmed');
  assert.equal(after.note, 'two people, one trapped');
  await closePages(a, b);
});

test('a tap on a marker, a row or a button counts even when a live redraw falls between press and release', async () => {
  const page = await newPage();
  await page.waitForSelector('#conn.on', WAIT);
  await page.waitForSelector('#list li', WAIT);
  await page.waitForSelector('g.victim circle.marker');
  const redraw = () => page.evaluate(() => window.__sarmap.render());
  // Press, force the redraw a live push would do, release: the sequence that lost taps when each
  // push rebuilt the markers, the rows and the detail.
  const tapAcrossRedraw = async (box) => {
    await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
    await page.mouse.down();
    await redraw();
    await page.mouse.up();
  };
  const shown = (vid) => page.waitForFunction((i) => !document.getElementById('detail').hidden &&
    document.getElementById('dettitle')?.textContent.startsWith(`V${i} `), vid, WAIT);
  // Live pushes move the markers (and could move rows) between the test measuring a target and
  // its press landing, by more the more loaded the machine is. So each tap is judged by what was
  // really under the pointer at press and at release, read in the page at those moments (capture
  // phase, before the page's own handlers), and a tap that did not land squarely on one target
  // is tried again rather than counted.
  const tapOn = async (measure, landed) => {
    const seen = [];
    for (let attempt = 0; attempt < 10; attempt++) {
      const box = await measure();
      await page.evaluate(() => {
        const under = (e) => {
          const hits = document.elementsFromPoint(e.clientX, e.clientY);
          return {
            markers: hits.filter((h) => h.matches('g.victim circle.marker')).map((h) => Number(h.closest('g.victim').dataset.id)),
            row: hits.find((h) => h.matches('#list li'))?.dataset.victimId ?? null,
            button: hits.find((h) => h.matches('#detail .actions button'))?.classList[0] ?? null,
          };
        };
        window.__tap = {};
        window.addEventListener('pointerdown', (e) => { window.__tap.press = under(e); }, { capture: true, once: true });
        window.addEventListener('pointerup', (e) => { window.__tap.release = under(e); }, { capture: true, once: true });
      });
      await tapAcrossRedraw(box);
      const hit = await (await page.waitForFunction(() => window.__tap.release && window.__tap, null, WAIT)).jsonValue();
      const got = landed(hit);
      if (got != null) return got;
      seen.push(hit);
    }
    assert.fail(`no tap landed squarely on its target in 10 tries: ${JSON.stringify(seen)}`);
  };

  // Marker: after Fit, one on the map (not under a map control) whose centre is nearer to it than
  // to any other marker by a margin (a tap picks the nearest marker centre within 22 px). The tap
  // must select the one marker under the pointer at release (alone there, it is the nearest).
  await page.click('#fit');
  const markerBox = async () => {
    // A try that hit two markers may have opened one of them: closed, so that only this try's
    // tap can open the detail checked below.
    const target = await page.evaluate(() => {
      if (!document.getElementById('detail').hidden) document.getElementById('closedet')?.click();
      const gs = [...document.querySelectorAll('g.victim')];
      const map = document.getElementById('map');
      const c = gs.map((g) => { const r = g.querySelector('circle.marker').getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2, r]; });
      for (const [i] of gs.entries()) {
        const [x, y, r] = c[i];
        const clear = c.every(([ox, oy], j) => j === i || Math.hypot(ox - x, oy - y) > 12);
        if (clear && map.contains(document.elementFromPoint(x, y))) return { x: r.x, y: r.y, width: r.width, height: r.height };
      }
      return gs.map((g, i) => `${g.dataset.id}@${c[i][0].toFixed(0)},${c[i][1].toFixed(0)}`).join(' ');
    });
    assert.equal(typeof target, 'object', `no victim marker clear of the others and of the controls: ${target}`);
    return target;
  };
  const markerId = await tapOn(markerBox, (hit) => (hit.release.markers.length === 1 ? hit.release.markers[0] : null));
  await shown(markerId);
  await page.click('#closedet');

  // Row, then a status button of its detail that changes the status (the earlier test may have
  // confirmed this victim already). A row or a button counts when the same one was under the
  // pointer at press and at release (a click needs both on the same element).
  const sameAtBoth = (key) => (hit) => (hit.press?.[key] != null && hit.press[key] === hit.release[key] ? hit.release[key] : null);
  const rowId = Number(await tapOn(() => page.$('#list li').then((row) => row.boundingBox()), sameAtBoth('row')));
  await shown(rowId);
  const next = (await page.getAttribute(`#list li[data-victim-id="${rowId}"]`, 'data-status')) === 'confirmed' ? 'rescued' : 'confirmed';
  const button = next === 'confirmed' ? 'confirm' : 'rescued';
  // Another button caught by a layout shift would change the status too; only the intended one
  // ends the tries, so the status is `next` in the end whatever was hit on the way.
  await tapOn(() => page.$eval(`#detail button.${button}`, (b) => { const r = b.getBoundingClientRect(); return { x: r.x, y: r.y, width: r.width, height: r.height }; }),
    (hit) => (sameAtBoth('button')(hit) === button ? button : null));
  await page.waitForSelector(`#list li[data-victim-id="${rowId}"][data-status="${next}"]`, WAIT);
  assert.equal((await api(`/victims/${rowId}`)).victim.status, next);
  await closePages(page);
});

test('the login link signs in with a strict cookie; a viewer cannot act, an operator can', async () => {
  // No session: the page says so instead of an empty map.
  const none = await newPage(null);
  await none.waitForSelector('#authmsg:not([hidden])', WAIT);
  assert.match(await none.textContent('#authmsg'), /Not signed in.*login link/);
  assert.equal(await none.textContent('#conn'), 'NOT SIGNED IN');

  const op = await newPage();
  assert.equal(op.url(), `${base}/`, 'the token left the address bar');
  assert.equal(await op.textContent('#who'), 'operator · operator');
  const [cookie] = await op.context().cookies();
  assert.equal(cookie.name, 'sarmap_session');
  assert.equal(cookie.httpOnly, true);
  assert.equal(cookie.sameSite, 'Strict');
  assert.equal(cookie.path, '/');
  assert.notEqual(cookie.value, OPERATOR, 'the cookie is a session, not the token');
  assert.equal(await op.evaluate(() => document.cookie), '', 'scripts cannot read it');

  const viewer = await newPage(VIEWER);
  assert.equal(await viewer.textContent('#who'), 'medic-1 · viewer');
  await viewer.waitForSelector('#list li', WAIT);
  const id = Number(await viewer.$eval('#list li', (li) => li.dataset.victimId));
  await viewer.click(`#list li[data-victim-id="${id}"]`);
  await viewer.waitForSelector('#viewonly:not([hidden])', WAIT);
  assert.equal(await viewer.isHidden('#detail .actions'), true, 'no write controls for a viewer');
  assert.equal(await viewer.isHidden('#noteform'), true);
  // Even a hand-made request from the viewer's page is refused by the server.
  const refused = await viewer.evaluate(async (vid) => {
    const r = await fetch(`/api/v1/victims/${vid}/actions`, { method: 'POST', headers: { 'content-type': 'application/json' }, body: '{"action":"false_alarm"}' });
    return [r.status, (await r.json()).error];
  }, id);
  assert.equal(refused[0], 403);
  assert.match(refused[1], /needs an operator/);
  assert.notEqual((await api(`/victims/${id}`)).victim.status, 'false_alarm');

  // The operator acts on the same victim; the viewer sees it live.
  await op.waitForSelector(`#list li[data-victim-id="${id}"]`, WAIT);
  await op.click(`#list li[data-victim-id="${id}"]`);
  await op.waitForSelector('#detail .actions button.false_alarm', WAIT);
  await op.click('#detail button.false_alarm');
  await viewer.waitForSelector(`#list li[data-victim-id="${id}"][data-status="false_alarm"]`, WAIT);
  assert.equal((await api(`/victims/${id}`)).victim.status, 'false_alarm');
  await op.click('#detail button.reopen');
  await viewer.waitForSelector(`#list li[data-victim-id="${id}"][data-status="detected"]`, WAIT);

  // Sign-out ends the session: the map then says how to sign in again.
  await viewer.click('#signout');
  await viewer.waitForURL(/\/login\?signed-out$/, WAIT);
  assert.match(await viewer.textContent('#loginmsg'), /Signed out/);
  await viewer.goto(base + '/');
  await viewer.waitForSelector('#authmsg:not([hidden])', WAIT);
  await closePages(none, op, viewer);
});
