// The WebXR teleop page (/xr) in a real browser with an emulated Meta Quest 3 (IWER), driven by
// web/tests/xr_browser.rs against real `taco sim`, `taco teleop` and `taco web` nodes.
//
//   BASE_URL=http://127.0.0.1:PORT TOKEN=... SHOTS_DIR=shots [CHROMIUM=/usr/bin/chromium] node xr.mjs
//
// IWER is injected with init scripts, so the page under test is the production page. The
// script logs in through the form, enters XR, scripts the right controller's grip pose and
// buttons (calibration gesture, a clutched move and turn, a socket closed mid-motion, bad
// frames on a fresh socket) and hands over to the Rust side at each checkpoint:
//   stdout: `@@sync NAME {json}`   stdin: one JSON line back (`{"ok":true}` or `{"error":"…"}`).
// Other stdout lines are the log. Exits 1 naming the step that failed.
import { openPage } from './launch.mjs';
import { mkdirSync } from 'node:fs';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import { createInterface } from 'node:readline';

const HERE = dirname(fileURLToPath(import.meta.url));
const BASE = (process.env.BASE_URL || '').replace(/\/+$/, '');
const TOKEN = process.env.TOKEN || '';
const SHOTS = process.env.SHOTS_DIR || 'shots';
const IWER_JS = join(HERE, 'node_modules/iwer/build/iwer.min.js');
const OVERALL_MS = 120_000;

let browser = null;
let page = null;
let current = 'start';
let passed = 0;
const pageErrors = [];
const consoleErrors = [];
const log = (msg) => process.stdout.write(`${msg}\n`);

// ---- the line protocol with the Rust side -----------------------------------------------------
const replies = [];
let waiting = null;
createInterface({ input: process.stdin }).on('line', (line) => {
  if (waiting) { const w = waiting; waiting = null; w(line); } else replies.push(line);
}).on('close', () => { if (waiting) waiting(null); });

async function sync(name, data = {}) {
  log(`@@sync ${name} ${JSON.stringify(data)}`);
  const line = replies.length ? replies.shift() : await new Promise((resolve) => { waiting = resolve; });
  if (line === null) throw new Error(`the test harness went away at ${name}`);
  const reply = JSON.parse(line);
  if (reply.error) throw new Error(`rust side at ${name}: ${reply.error}`);
  return reply;
}

async function finish(code, why) {
  if (why) log(`FAIL [${current}]: ${why}`);
  if (code !== 0 && page) {
    try {
      await page.screenshot({ path: join(SHOTS, 'xr-failure.png'), timeout: 5000 });
      log(`  page state: ${JSON.stringify(await page.evaluate(() => ({ state: tacoXr.state, counters: tacoXr.counters, status: tacoXr.lastStatus, hud: document.getElementById('hud').textContent })))}`);
    } catch { /* ignore */ }
  }
  if (consoleErrors.length) log(`console errors:\n  ${consoleErrors.join('\n  ')}`);
  try { if (browser) await browser.close(); } catch { /* ignore */ }
  if (code === 0) log(`ok: all ${passed} steps passed`);
  process.exit(code);
}

setTimeout(() => { finish(1, `overall timeout of ${OVERALL_MS / 1000} s`); }, OVERALL_MS).unref();

function assert(cond, msg) { if (!cond) throw new Error(msg); }

async function step(name, fn) {
  current = name;
  const errsBefore = pageErrors.length;
  const t0 = Date.now();
  try {
    await fn();
  } catch (e) {
    await finish(1, e && e.message ? e.message.split('\n').slice(0, 8).join('\n') : String(e));
  }
  if (pageErrors.length > errsBefore) await finish(1, `uncaught page error: ${pageErrors.slice(errsBefore).join(' | ')}`);
  if (consoleErrors.length) await finish(1, `console error: ${consoleErrors.join(' | ')}`);
  passed++;
  // Frame pacing over the step (a hitch over 100 ms is teleop's staleness rule).
  const frames = page ? await page.evaluate(() => {
    const f = { fps: tacoXr.state.fps, max_gap_ms: tacoXr.state.maxFrameGapMs, sent: tacoXr.counters.sent };
    tacoXr.state.maxFrameGapMs = 0;
    return f;
  }).catch(() => null) : null;
  const pacing = frames && frames.max_gap_ms ? `, ${frames.fps.toFixed(0)} fps, longest frame gap ${frames.max_gap_ms.toFixed(0)} ms` : '';
  log(`ok ${passed} - ${name} (${Date.now() - t0} ms${pacing})`);
}

const shot = (name) => page.screenshot({ path: join(SHOTS, name) });
const sleep = (ms) => new Promise((r) => { setTimeout(r, ms); });
const teleopState = () => page.evaluate(() => tacoXr.lastStatus && tacoXr.lastStatus.teleop && tacoXr.lastStatus.teleop.state);

async function waitTeleop(state, timeout = 5000) {
  await page.waitForFunction((s) => tacoXr.lastStatus && tacoXr.lastStatus.teleop && tacoXr.lastStatus.teleop.state === s, state, { timeout, polling: 20 })
    .catch(async () => { throw new Error(`teleop never became ${state} (it is ${await teleopState()}; message ${JSON.stringify(await page.evaluate(() => tacoXr.lastStatus && tacoXr.lastStatus.teleop && tacoXr.lastStatus.teleop.message))})`); });
}

// ---- the emulated headset (runs in the page before its scripts) -------------------------------
function installHeadset() {
  /* global IWER */
  const dev = new IWER.XRDevice(IWER.metaQuest3);
  // The test page is plain http on 127.0.0.1 in a Chromium without XR hardware: replace its
  // (empty) native runtime.
  dev.installRuntime({ forceInstall: true });
  const right = dev.controllers.right;
  // IWER marks every space as emulated; a headset's tracked controller is not.
  for (const c of [dev.controllers.left, dev.controllers.right]) c.inputSource.gripSpace[IWER.P_SPACE].emulated = false;
  // The grip space is the controller (target ray) pose times a fixed offset: invert it, so that
  // the test scripts the pose the page reads.
  const m = IWER.metaQuest3.controllerConfig.layout.right.gripOffsetMatrix;
  const qmul = (a, b) => [
    a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1],
    a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0],
    a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3],
    a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2],
  ];
  const conj = (q) => [-q[0], -q[1], -q[2], q[3]];
  const rotate = (q, v) => qmul(qmul(q, [v[0], v[1], v[2], 0]), conj(q)).slice(0, 3);
  const fromMatrix = () => { // column-major rotation → quaternion
    const [a, b, c, , d, e, f, , g, h, i] = m; // m00 m10 m20 . m01 m11 m21 . m02 m12 m22
    const t = a + e + i;
    let q;
    if (t > 0) { const s = Math.sqrt(t + 1) * 2; q = [(f - h) / s, (g - c) / s, (b - d) / s, s / 4]; }
    else if (a > e && a > i) { const s = Math.sqrt(1 + a - e - i) * 2; q = [s / 4, (d + b) / s, (g + c) / s, (f - h) / s]; }
    else if (e > i) { const s = Math.sqrt(1 + e - a - i) * 2; q = [(d + b) / s, s / 4, (h + f) / s, (g - c) / s]; }
    else { const s = Math.sqrt(1 + i - a - e) * 2; q = [(g + c) / s, (h + f) / s, s / 4, (b - d) / s]; }
    const n = Math.hypot(...q);
    return q.map((x) => x / n);
  };
  const qOff = fromMatrix();
  const tOff = [m[12], m[13], m[14]];
  const yawQ = (deg) => [0, Math.sin((deg * Math.PI) / 360), 0, Math.cos((deg * Math.PI) / 360)];
  const grip = { p: [0.2, 1.1, -0.4], yaw: 0 };
  function setGrip(p, yaw) {
    grip.p = p.slice();
    grip.yaw = yaw;
    const cq = qmul(yawQ(yaw), conj(qOff));
    const off = rotate(cq, tOff);
    right.position.set(p[0] - off[0], p[1] - off[1], p[2] - off[2]);
    right.quaternion.set(cq[0], cq[1], cq[2], cq[3]);
  }
  /** Moves the grip linearly to `p` (metres) and yaw (degrees about +y) over `ms`. */
  function moveTo(p, yaw, ms) {
    const from = { p: grip.p.slice(), yaw: grip.yaw };
    const t0 = performance.now();
    return new Promise((resolve) => {
      const tick = () => {
        const a = Math.min(1, (performance.now() - t0) / ms);
        setGrip(from.p.map((x, k) => x + (p[k] - x) * a), from.yaw + (yaw - from.yaw) * a);
        if (a < 1) setTimeout(tick, 4); else resolve();
      };
      tick();
    });
  }
  setGrip(grip.p, 0);
  window.__headset = {
    dev, grip, setGrip, moveTo,
    press: (id, v) => right.updateButtonValue(id, v),
  };
}

// ---- the test -----------------------------------------------------------------------------------
async function main() {
  assert(BASE, 'BASE_URL is not set');
  assert(TOKEN, 'TOKEN is not set');
  mkdirSync(SHOTS, { recursive: true });
  // No request may leave the server under test (the page works offline).
  const external = [];
  ({ browser, page } = await openPage({ base: BASE, viewport: { width: 960, height: 600 }, timeoutMs: 10_000, pageErrors, consoleErrors, external }));
  await page.addInitScript({ path: IWER_JS });
  await page.addInitScript(installHeadset);
  const P0 = [0.2, 1.1, -0.4];
  const hs = (fn, ...args) => page.evaluate(fn, args);
  const press = (id, v) => hs(([i, x]) => __headset.press(i, x), id, v);
  const click = async (id, holdMs = 250) => { await press(id, 1); await sleep(holdMs); await press(id, 0); await sleep(150); };

  await step('the page asks for the token and refuses a wrong one', async () => {
    await page.goto(`${BASE}/xr?robot=r1&hand=right`);
    await page.waitForSelector('[data-testid="xr-login"]:not([hidden])');
    const html = await page.content();
    assert(!html.includes(TOKEN), 'the page carries the token');
    await page.fill('[data-testid="xr-token"]', 'not-the-token');
    await page.click('[data-testid="xr-login-submit"]');
    await page.waitForFunction(() => /wrong token/.test(document.querySelector('[data-testid="xr-login-msg"]').textContent));
  });

  await step('logging in shows the robot, hand and camera choice', async () => {
    await page.fill('[data-testid="xr-token"]', TOKEN);
    await page.click('[data-testid="xr-login-submit"]');
    await page.waitForSelector('[data-testid="xr-setup"]:not([hidden])');
    await page.waitForSelector('[data-testid="xr-enter"]:not([disabled])');
    assert(await page.inputValue('[data-testid="xr-robot"]') === 'r1', 'robot is not r1');
    assert(await page.inputValue('[data-testid="xr-hand"]') === 'right', 'hand is not right');
    assert(/passthrough/.test(await page.textContent('[data-testid="xr-enter"]')), 'Quest 3 offers immersive-ar, the button should say passthrough');
    const cams = await page.$$eval('[data-testid="xr-camera"] option', (os) => os.map((o) => o.value).filter(Boolean));
    assert(cams.length > 0, 'no camera offered (GET /api/live robots[].cameras)');
    await page.selectOption('[data-testid="xr-camera"]', cams.find((c) => /rgb/.test(c)) || cams[0]);
    await page.waitForFunction(() => Number(document.querySelector('[data-testid="xr-cam"]').dataset.frames || 0) >= 2, null, { timeout: 10_000 });
    await shot('xr-01-setup.png');
  });

  await step('Enter XR opens an immersive-ar session and the socket', async () => {
    await page.click('[data-testid="xr-enter"]');
    await page.waitForFunction(() => tacoXr.state.phase === 'xr' && tacoXr.state.link === 'open' && tacoXr.lastStatus, null, { timeout: 10_000 });
    const st = await page.evaluate(() => tacoXr.state);
    assert(st.mode === 'immersive-ar', `mode ${st.mode}`);
    await waitTeleop('uncalibrated');
    // Samples flow at the frame rate, and the server's clock is measured.
    await page.waitForFunction(() => tacoXr.lastStatus.link.clock_measured && tacoXr.lastStatus.link.sample_hz > 20, null, { timeout: 5000 });
    const s = await page.evaluate(() => ({ sent: tacoXr.counters.sent, frames: tacoXr.counters.frames, fps: tacoXr.state.fps, link: tacoXr.lastStatus.link }));
    log(`  frames ${s.frames}, sent ${s.sent}, page ${s.fps.toFixed(1)} fps, server ${s.link.sample_hz} Hz, rtt ${s.link.rtt_ms} ms`);
    await sync('entered', { fps: s.fps, sample_hz: s.link.sample_hz });
  });

  await step('calibration gesture: grip, 20 cm along the robot\'s +x, menu', async () => {
    await click('squeeze');
    await waitTeleop('calibrating');
    // The robot's +x is tracking -z (straight ahead of the operator).
    await hs(([p]) => __headset.moveTo([p[0], p[1], p[2] - 0.2], 0, 1000), P0);
    await sleep(300);
    await click('a-button');
    await waitTeleop('idle');
    const msg = await page.evaluate(() => tacoXr.lastStatus.teleop.message);
    assert(/calibrated/.test(msg || ''), `message after calibration: ${msg}`);
    await page.waitForFunction(() => /IDLE/.test(document.getElementById('hud').textContent));
    await shot('xr-02-calibrated.png');
    await sync('calibrated');
  });

  const P1 = [P0[0], P0[1], P0[2] - 0.2];
  await step('clutched: 10 cm along the robot\'s y, then 30° about the vertical', async () => {
    await press('squeeze', 1);
    await waitTeleop('engaged');
    await sleep(300);
    // Robot +y = up × +x = tracking -x.
    await hs(([p]) => __headset.moveTo([p[0] - 0.1, p[1], p[2]], 0, 1500), P1);
    await sleep(300);
    await hs(([p]) => __headset.moveTo([p[0] - 0.1, p[1], p[2]], 30, 1000), P1);
    await sleep(800);
    await shot('xr-03-engaged.png');
    await press('squeeze', 0);
    await waitTeleop('idle');
    const counters = await page.evaluate(() => tacoXr.lastStatus.link);
    await sync('moved', { published: counters.published });
  });

  await step('closing the socket mid-motion disengages and stops the robot', async () => {
    await press('squeeze', 1);
    await waitTeleop('engaged');
    await sleep(200);
    // Back along the robot's -y, slowly: the socket closes halfway.
    hs(([p]) => { __headset.moveTo([p[0], p[1], p[2]], 30, 2500); }, P1);
    await sleep(700);
    await sync('closing');
    await page.evaluate(() => tacoXr.socket.close(1000, 'test closes the socket'));
    await page.waitForFunction(() => tacoXr.state.link === 'closed');
    const sent = await page.evaluate(() => tacoXr.counters.sent);
    await sleep(300);
    assert(await page.evaluate(() => tacoXr.counters.sent) === sent, 'samples were sent after the socket closed');
    await page.waitForFunction(() => /link closed/.test(document.getElementById('hud').textContent));
    await shot('xr-04-closed.png');
    await sync('closed');
    await press('squeeze', 0);
    await sleep(2000); // the rest of the move, not followed
  });

  await step('bad frames on a fresh socket are refused and counted', async () => {
    await page.evaluate(() => tacoXr.session.end());
    await page.waitForFunction(() => tacoXr.state.phase === 'ready' && !tacoXr.session);
    await page.waitForSelector('[data-testid="xr-reconnect"]:not([hidden])');
    await page.click('[data-testid="xr-reconnect"]');
    await page.waitForFunction(() => tacoXr.state.link === 'open' && tacoXr.lastStatus && tacoXr.lastStatus.link.clock_measured, null, { timeout: 5000 });
    const sent = await page.evaluate(() => {
      const sample = (seq, t, p, extra = {}) => JSON.stringify({ type: 'sample', seq, t_ms: t, p, q: [0, 0, 0, 1], valid: true, grip: false, trigger: 0, menu: false, stick: [0, 0], stick_pressed: false, ...extra });
      const raw = (s) => tacoXr.sendRaw(s);
      let t = performance.now();
      raw(sample(1, t, [0.111, 0.111, 0.111]).replace('"t_ms":' + t, '"t_ms":NaN')); // not JSON
      raw(sample(2, t + 1, [0.222, 0.222, 0.222]).replace('"seq":2', '"seq":"2"')); // wrong type
      raw(sample(3, t + 2, [0.333, 0.333, 0.333], { pad: 'x'.repeat(5000) })); // oversize
      raw(sample(4, t + 3, [0.777, 0.777, 0.777], { q: [0, 0, 0, 2] })); // non-unit quaternion
      raw(sample(5, t + 4, [0.666, 0.666, 0.666], { trigger: 1.5 })); // trigger out of range
      t += 10;
      for (let i = 0; i < 500; i++) raw(sample(6 + i, t + i * 0.01, [0.555, 0.555, 0.555], { valid: false }));
      return 505;
    });
    await page.waitForFunction(() => {
      const r = tacoXr.lastStatus.link.refused || {};
      return (r.malformed || 0) >= 2 && (r.oversize || 0) >= 1 && (r.invalid || 0) >= 2 && (r.flood || 0) >= 400;
    }, null, { timeout: 5000 }).catch(async () => { throw new Error(`page status refused: ${JSON.stringify(await page.evaluate(() => tacoXr.lastStatus.link))}`); });
    await sleep(400); // one more status
    const link = await page.evaluate(() => tacoXr.lastStatus.link);
    const hud = await page.textContent('[data-testid="xr-hud"]');
    assert(/refused: .*flood \d+/.test(hud), `the HUD does not show the refusals:\n${hud}`);
    assert(await page.evaluate(() => tacoXr.counters.refused) >= 1, 'no refused message reached the page');
    log(`  page status link: ${JSON.stringify(link)}`);
    await shot('xr-05-refused.png');
    await sync('bad-frames', { sent, link });
  });

  await step('no request left the server under test', async () => {
    assert(external.length === 0, `external requests: ${external.join(', ')}`);
  });
  await finish(0);
}

main().catch((e) => finish(1, e && e.stack ? e.stack : String(e)));
