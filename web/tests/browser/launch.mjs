// One way to open the page under test for every browser script: Debian's chromium (headless,
// without the background services this closed network refuses), a page whose uncaught errors
// and console errors land in the caller's lists, and every request to another host recorded —
// nothing may leave the server under test.
import { chromium } from 'playwright-core';

const ARGS = ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync'];

/**
 * Launches chromium and opens a page on `base`'s host. `pageErrors`, `consoleErrors` and
 * `external` are the caller's arrays; console lines matching `Failed to load resource` are the
 * browser's log of intended 404/401 answers and are not errors.
 */
export async function openPage({ base, viewport, timeoutMs, pageErrors, consoleErrors, external }) {
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: ARGS,
  });
  const context = await browser.newContext({ viewport });
  const page = await context.newPage();
  page.setDefaultTimeout(timeoutMs);
  page.on('pageerror', (e) => pageErrors.push(e && e.message ? e.message : String(e)));
  page.on('console', (m) => {
    if (m.type() !== 'error') return;
    const text = m.text();
    if (/Failed to load resource/i.test(text)) return;
    consoleErrors.push(text);
  });
  const host = new URL(base).host;
  page.on('request', (r) => {
    const u = new URL(r.url());
    if (/^(https?|wss?):$/.test(u.protocol) && u.host !== host) external.push(r.url());
  });
  return { browser, page };
}
