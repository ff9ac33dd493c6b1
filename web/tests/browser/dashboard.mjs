// Browser test of the taco web dashboard against a running `taco web`.
//
//   BASE_URL=http://127.0.0.1:PORT SHOTS_DIR=shots EXPECT_EPISODES=3 EXPECT_DATASET=demo \
//   [EXPECT_RUNS=1] [EXPECT_EVAL=1] [CHROMIUM=/usr/bin/chromium] node dashboard.mjs
//
// Prints each step as it passes; exits 1 naming the step that failed (0 when all pass).
import { openPage } from './launch.mjs';
import { mkdirSync } from 'node:fs';
import { join } from 'node:path';

const BASE = (process.env.BASE_URL || '').replace(/\/+$/, '');
const SHOTS = process.env.SHOTS_DIR || 'shots';
const EXPECT_EPISODES = process.env.EXPECT_EPISODES ? Number(process.env.EXPECT_EPISODES) : null;
const EXPECT_DATASET = process.env.EXPECT_DATASET || '';
const EXPECT_RUNS = process.env.EXPECT_RUNS === '1';
const EXPECT_EVAL = process.env.EXPECT_EVAL === '1';
const OVERALL_MS = 90_000;

let browser = null;
let page = null;
let current = 'start';
let passed = 0;
const pageErrors = [];
const consoleErrors = [];

function log(msg) { process.stdout.write(`${msg}\n`); }

async function finish(code, why) {
  if (why) log(`FAIL [${current}]: ${why}`);
  if (code !== 0 && page) {
    try { await page.screenshot({ path: join(SHOTS, 'failure.png'), fullPage: true, timeout: 5000 }); log(`  screenshot: ${join(SHOTS, 'failure.png')}`); } catch { /* ignore */ }
  }
  if (consoleErrors.length) log(`console errors:\n  ${consoleErrors.join('\n  ')}`);
  try { if (browser) await browser.close(); } catch { /* ignore */ }
  if (code === 0) log(`ok: all ${passed} steps passed`);
  process.exit(code);
}

const overall = setTimeout(() => { finish(1, `overall timeout of ${OVERALL_MS / 1000} s`); }, OVERALL_MS);

function assert(cond, msg) { if (!cond) throw new Error(msg); }

async function step(name, fn) {
  current = name;
  const errsBefore = pageErrors.length;
  try {
    await fn();
  } catch (e) {
    await finish(1, e && e.message ? e.message.split('\n').slice(0, 6).join('\n') : String(e));
  }
  if (pageErrors.length > errsBefore) await finish(1, `uncaught page error: ${pageErrors.slice(errsBefore).join(' | ')}`);
  if (consoleErrors.length) await finish(1, `console error: ${consoleErrors.join(' | ')}`);
  passed++;
  log(`ok ${passed} - ${name}`);
}

const shot = (name) => page.screenshot({ path: join(SHOTS, name), fullPage: true });
const attr = (sel, name) => page.locator(sel).first().getAttribute(name);
const num = (v) => (v === null || v === undefined || v === '' ? NaN : Number(v));
const playerT = async () => num(await attr('[data-testid="player"]', 'data-t'));
const cursorT = async () => num(await attr('[data-testid="plot"][data-cursor-t]', 'data-cursor-t'));
const frameTimes = () => page.$$eval('[data-testid="camera"]', (els) => els.map((e) => [e.getAttribute('data-stream'), e.getAttribute('data-frame-t')]));

async function main() {
  assert(BASE, 'BASE_URL is not set');
  mkdirSync(SHOTS, { recursive: true });
  // No request may leave the server under test (the page works offline).
  const external = [];
  ({ browser, page } = await openPage({ base: BASE, viewport: { width: 1440, height: 900 }, timeoutMs: 15_000, pageErrors, consoleErrors, external }));

  let rowCount = 0;
  let secondId = '';
  let dataset = EXPECT_DATASET;

  await step('episode browser lists the episodes', async () => {
    await page.goto(`${BASE}/`);
    await page.waitForSelector('[data-testid="episode-row"]');
    rowCount = await page.locator('[data-testid="episode-row"]').count();
    if (EXPECT_EPISODES !== null) assert(rowCount === EXPECT_EPISODES, `expected ${EXPECT_EPISODES} episode rows, got ${rowCount}`);
    assert(rowCount >= 2, `need at least 2 episodes for this test, got ${rowCount}`);
    const stat = await page.locator('[data-testid="stat-count"]').textContent();
    assert(Number(stat) === rowCount, `stats count ${stat} != ${rowCount} rows`);
    await shot('01-episodes.png');
  });

  await step('filter box narrows to one episode and clears', async () => {
    const row2 = page.locator('[data-testid="episode-row"]').nth(1);
    secondId = await row2.getAttribute('data-episode-id');
    if (!dataset) dataset = await row2.getAttribute('data-dataset');
    assert(secondId, 'second row has no data-episode-id');
    await page.fill('[data-testid="filter"]', secondId);
    await page.waitForFunction((id) => {
      const rows = [...document.querySelectorAll('[data-testid="episode-row"]')];
      return rows.length === 1 && rows[0].getAttribute('data-episode-id') === id;
    }, secondId, { timeout: 5000 }).catch(async () => {
      const n = await page.locator('[data-testid="episode-row"]').count();
      throw new Error(`filtering by ${secondId} left ${n} rows, expected exactly 1 with that id`);
    });
    const stat = await page.locator('[data-testid="stat-count"]').textContent();
    assert(Number(stat) === 1, `stats count after filtering is ${stat}, expected 1`);
    await page.fill('[data-testid="filter"]', '');
    await page.waitForFunction((n) => document.querySelectorAll('[data-testid="episode-row"]').length === n, rowCount, { timeout: 5000 });
  });

  let firstId = '';
  await step('row click opens the episode view', async () => {
    const row1 = page.locator('[data-testid="episode-row"]').first();
    firstId = await row1.getAttribute('data-episode-id');
    await row1.click();
    await page.waitForSelector('[data-testid="player"]');
    assert(new URL(page.url()).pathname.includes(`/episodes/`), `URL did not change to the episode view: ${page.url()}`);
    assert(decodeURIComponent(new URL(page.url()).pathname).endsWith(`/${firstId}`), `URL ${page.url()} is not episode ${firstId}`);
  });

  await step('every camera shows a frame', async () => {
    await page.waitForSelector('[data-testid="camera"]');
    await page.waitForFunction(() => {
      const cams = [...document.querySelectorAll('[data-testid="camera"]')];
      return cams.length > 0 && cams.every((c) => c.getAttribute('data-frame-t') && Number.isFinite(Number(c.getAttribute('data-frame-t'))));
    }, null, { timeout: 15_000 }).catch(async () => {
      const f = await frameTimes();
      throw new Error(`cameras without a frame: ${f.filter(([, t]) => !t).map(([s]) => s).join(', ') || '(no camera)'}`);
    });
    await page.waitForSelector('[data-testid="plot"][data-cursor-t]', { timeout: 15_000 }).catch(async () => {
      const card = await page.locator('[data-testid="plots"] [data-testid="error-card"]').first().textContent().catch(() => null);
      throw new Error(`no plot with data-cursor-t${card ? ` (error card: ${card})` : ''}`);
    });
  });

  let t0 = 0;
  let c0 = 0;
  let f0 = [];
  await step('"Open in Foxglove / Rerun" downloads the raw MCAP', async () => {
    await page.click('[data-testid="open-in-viewer"] summary');
    const link = page.locator('[data-testid="download-raw"]');
    const href = await link.getAttribute('href');
    assert(href.endsWith(`/${firstId}/raw.mcap`), `download link ${href}`);
    assert((await link.getAttribute('download')) === `${firstId}.mcap`, 'the link names the file');
    const got = await page.evaluate(async (u) => {
      const r = await fetch(u);
      const b = new Uint8Array(await r.arrayBuffer());
      return { status: r.status, bytes: b.length, magic: Array.from(b.slice(0, 8)) };
    }, href);
    assert(got.status === 200 && got.bytes > 1000, `download: ${JSON.stringify(got)}`);
    // MCAP's magic: 0x89 "MCAP0" \r \n.
    assert(JSON.stringify(got.magic) === JSON.stringify([0x89, 77, 67, 65, 80, 48, 13, 10]), `not an MCAP file: ${got.magic}`);
  });

  await step('play advances time, cursor and frames', async () => {
    t0 = await playerT();
    c0 = await cursorT();
    f0 = await frameTimes();
    assert(Number.isFinite(t0) && Number.isFinite(c0), `player data-t (${t0}) or plot data-cursor-t (${c0}) is not a number`);
    const duration = num(await attr('[data-testid="player"]', 'data-duration'));
    await page.click('[data-testid="play"]');
    await page.waitForTimeout(1500);
    const t1 = await playerT();
    const c1 = await cursorT();
    const f1 = await frameTimes();
    assert(t1 > t0 + 0.2 || (t1 >= duration - 1e-3 && t1 > t0), `playback time did not advance: ${t0} → ${t1}`);
    assert(c1 !== c0, `plot cursor did not move: ${c0} → ${c1}`);
    const changed = f1.filter(([s, t], i) => f0[i] && f0[i][0] === s && t !== f0[i][1]);
    assert(changed.length > 0, `no camera frame changed during playback: ${JSON.stringify(f0)} → ${JSON.stringify(f1)}`);
    if (changed.length < f1.length) log(`  note: ${f1.length - changed.length} camera(s) showed no new frame in 1.5 s`);
    await page.click('[data-testid="play"]');
    await page.waitForFunction(() => document.querySelector('[data-testid="player"]').getAttribute('data-playing') === 'false', null, { timeout: 3000 });
  });

  let mid = 0;
  await step('scrubber seeks, moves the cursor and sets ?t=', async () => {
    mid = await page.$eval('[data-testid="scrubber"]', (el) => {
      const m = (Number(el.min) + Number(el.max)) / 2;
      el.value = String(m);
      el.dispatchEvent(new Event('input', { bubbles: true }));
      el.dispatchEvent(new Event('change', { bubbles: true }));
      return Number(el.value);
    });
    await page.waitForFunction((m) => Math.abs(Number(document.querySelector('[data-testid="player"]').getAttribute('data-t')) - m) < 0.01, mid, { timeout: 3000 })
      .catch(async () => { throw new Error(`player time ${await playerT()} did not go to the scrubber's ${mid}`); });
    const c = await cursorT();
    assert(Math.abs(c - mid) < 0.01, `plot cursor at ${c}, expected ~${mid}`);
    await page.waitForFunction((m) => {
      const t = new URLSearchParams(location.search).get('t');
      return t !== null && Math.abs(Number(t) - m) < 0.01;
    }, mid, { timeout: 3000 }).catch(() => { throw new Error(`URL ${page.url()} has no t≈${mid.toFixed(3)}`); });
  });

  await step('ArrowRight steps one frame', async () => {
    const rate = num(await attr('[data-testid="player"]', 'data-rate'));
    assert(rate > 0, `player data-rate is ${rate}`);
    await page.evaluate(() => { if (document.activeElement && document.activeElement !== document.body) document.activeElement.blur(); });
    const before = await playerT();
    await page.keyboard.press('ArrowRight');
    await page.waitForFunction((b) => Number(document.querySelector('[data-testid="player"]').getAttribute('data-t')) !== b, before, { timeout: 3000 });
    const after = await playerT();
    assert(Math.abs(after - before - 1 / rate) < 0.0025, `ArrowRight moved ${before} → ${after}, expected +${(1 / rate).toFixed(4)} s`);
    await shot('02-episode.png');
  });

  const tag = `e2e-${Date.now().toString(36)}`;
  let curation = true;
  await step('tag is added and saved', async () => {
    const input = page.locator('[data-testid="tag-input"]');
    if (await input.isDisabled()) { curation = false; log('  note: read-only server, curation steps skipped'); return; }
    await input.fill(tag);
    await input.press('Enter');
    await page.waitForSelector('[data-testid="saved"]', { state: 'visible', timeout: 10_000 }).catch(async () => {
      const err = await page.locator('[data-testid="save-error"]').textContent().catch(() => '');
      throw new Error(`no saved state after adding the tag${err ? `: ${err}` : ''}`);
    });
  });

  if (curation) {
    await step('tag survives a reload', async () => {
      await page.reload();
      await page.waitForSelector(`[data-testid="tag"][data-tag="${tag}"]`, { timeout: 10_000 }).catch(async () => {
        const tags = await page.$$eval('[data-testid="tag"]', (els) => els.map((e) => e.textContent));
        throw new Error(`tag chip ${tag} missing after reload; chips: ${JSON.stringify(tags)}`);
      });
      const text = await page.locator(`[data-testid="tag"][data-tag="${tag}"]`).textContent();
      assert(text.includes(tag), `tag chip text ${JSON.stringify(text)} lacks ${tag}`);
    });

    await step('tag is removed again', async () => {
      await page.click(`[data-testid="tag"][data-tag="${tag}"] [data-testid="tag-remove"]`);
      await page.waitForSelector(`[data-testid="tag"][data-tag="${tag}"]`, { state: 'detached', timeout: 5000 });
      await page.waitForSelector('[data-testid="saved"]', { state: 'visible', timeout: 10_000 });
    });
  }

  await step('unknown episode shows an error card', async () => {
    await page.goto(`${BASE}/episodes/${encodeURIComponent(dataset)}/does-not-exist`);
    const card = page.locator('[data-testid="error-card"]').first();
    await card.waitFor({ state: 'visible', timeout: 10_000 });
    const text = (await card.textContent()) || '';
    assert(text.trim().length > 0, 'the error card is empty');
    log(`  error card: ${text.trim().slice(0, 120)}`);
  });

  await step('live page renders', async () => {
    await page.goto(`${BASE}/`);
    await page.waitForSelector('[data-testid="episode-row"]');
    await page.click('[data-testid="nav-live"]');
    await page.waitForSelector('[data-testid="live-page"]');
    assert(new URL(page.url()).pathname === '/live', `nav went to ${page.url()}`);
    await page.waitForFunction(() => !/connecting/.test(document.querySelector('.poll-status')?.textContent || ''), null, { timeout: 5000 }).catch(() => {});
    await page.waitForTimeout(1200); // a few polls, camera previews
    await shot('03-live.png');
  });

  await step('training page renders', async () => {
    await page.click('[data-testid="nav-training"]');
    await page.waitForSelector('[data-testid="training-page"][data-loaded="true"]', { timeout: 10_000 });
    if (EXPECT_RUNS) {
      await page.waitForSelector('[data-testid="run"]', { timeout: 10_000 }).catch(() => { throw new Error('no training run shown (EXPECT_RUNS=1)'); });
      await page.waitForSelector('[data-testid="loss-plot"]', { timeout: 10_000 }).catch(() => { throw new Error('no loss curve shown (EXPECT_RUNS=1)'); });
    }
    if (EXPECT_EVAL) {
      await page.waitForSelector('[data-testid="eval-table"]', { timeout: 10_000 }).catch(() => { throw new Error('no evaluation table shown (EXPECT_EVAL=1)'); });
      // The experiment report beside it: its verdict, its tables and its plot, decoded.
      await page.waitForSelector('[data-testid="report"] [data-testid="verdict"]', { timeout: 10_000 }).catch(() => { throw new Error('no experiment report shown (EXPECT_EVAL=1)'); });
      await page.waitForFunction(() => {
        const img = document.querySelector('[data-testid="report"] img[data-testid="report-plot"]');
        return img && img.complete && img.naturalWidth > 0;
      }, null, { timeout: 10_000 }).catch(() => { throw new Error('the report\'s plot did not load'); });
    }
    await page.waitForTimeout(300);
    await shot('04-training.png');
  });

  await step('back button returns to the live page', async () => {
    await page.goBack();
    await page.waitForSelector('[data-testid="live-page"]', { timeout: 5000 });
    assert(external.length === 0, `requests left the server: ${external.slice(0, 5).join(', ')}`);
  });

  clearTimeout(overall);
  await finish(0);
}

main().catch((e) => finish(1, e && e.stack ? e.stack : String(e)));
