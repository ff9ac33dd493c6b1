// The episode view's cameras: one tile per stream of the current view, showing the frame at or
// just before the clock's time, one request in flight per tile, its object URLs freed when the
// tile goes (view switch, page left).

import { errorCard, fill, h } from '../dom.js';
import { enc, isAbort } from '../format.js';

/** The camera tiles of an episode; ctx: episodeContext(). build() makes the current view's tiles. */
export function makeCameras(ctx) {
  const { scope, ep, base, clock } = ctx;
  const camsEl = h('div', { class: 'cams', 'data-testid': 'cameras' });
  let cams = [];

  function buildCameras() {
    for (const c of cams) dropCamera(c);
    const streams = (ep.cameras && ep.cameras[ctx.view]) || [];
    cams = streams.map(makeCamera);
    fill(camsEl, ...cams.map((c) => c.tile));
    if (!cams.length) camsEl.append(h('div', { class: 'muted pad' }, `No camera streams in the ${ctx.view} view.`));
  }

  function makeCamera(stream) {
    const img = h('img', { class: 'cam-img', 'data-testid': 'camera', 'data-stream': stream, alt: stream, draggable: 'false' });
    const tlabel = h('span', { class: 'cam-t' });
    const note = h('div', { class: 'cam-note', hidden: true });
    const tile = h('figure', { class: 'cam' }, h('div', { class: 'cam-frame' }, img, note), h('figcaption', null, h('span', { class: 'cam-name' }, stream), tlabel));
    return { stream, img, tlabel, note, tile, busy: false, lastReq: null, shownT: null, url: null, pendingUrl: null, pendingDone: null, retryAt: 0, retryTimer: 0, alive: true };
  }

  /** The tile is gone (view switch, page left): free its object URLs, also one still decoding. */
  function dropCamera(c) {
    c.alive = false;
    c.img.onload = c.img.onerror = null;
    if (c.url) URL.revokeObjectURL(c.url);
    c.url = null;
    if (c.pendingUrl) URL.revokeObjectURL(c.pendingUrl);
    c.pendingUrl = null;
    if (c.pendingDone) { const done = c.pendingDone; c.pendingDone = null; done(); }
  }

  function pumpCamera(c) {
    if (!c.alive || c.busy || !scope.alive) return;
    const t = clock.t;
    if (c.lastReq !== null && Math.abs(t - c.lastReq) < 1e-9) return;
    // the frame shown is still the one "at or just before t": no request needed
    if (c.shownT !== null && t >= c.shownT && t < c.shownT + 0.5 / clock.rate) return;
    const now = Date.now();
    if (now < c.retryAt) {
      if (!c.retryTimer) c.retryTimer = scope.later(() => { c.retryTimer = 0; pumpCamera(c); }, c.retryAt - now + 5);
      return;
    }
    c.busy = true;
    c.lastReq = t;
    // 6 decimals: a +1 frame step must never round below that frame's time
    const url = `${base}/frame?view=${enc(ctx.view)}&stream=${enc(c.stream)}&t_s=${t.toFixed(6)}`;
    scope.api(url, { raw: true })
      .then(async (res) => {
        const ft = parseFloat(res.headers.get('x-frame-t-s'));
        const blob = await res.blob();
        if (!c.alive || !scope.alive) return;
        await showFrame(c, blob, Number.isFinite(ft) ? ft : t);
        if (!c.alive) return;
        c.note.hidden = true;
        fill(c.note);
      })
      .catch((e) => {
        if (isAbort(e) || !c.alive) return;
        c.note.hidden = false;
        if (e.status === 404) {
          fill(c.note, h('span', { class: 'muted' }, e.message || 'no frame'));
          c.retryAt = Date.now() + 2000; // the stream has no frame: do not ask every animation frame
          c.lastReq = null;
        } else {
          fill(c.note, errorCard(`${c.stream}: frame failed`, e));
          c.retryAt = Date.now() + 1000;
          c.lastReq = null;
        }
      })
      .finally(() => {
        c.busy = false;
        if (c.alive && scope.alive) pumpCamera(c);
      });
  }

  function showFrame(c, blob, ft) {
    return new Promise((resolve) => {
      // the tile may have been dropped while the frame was in flight: no URL for a dead tile
      if (!c.alive || !scope.alive) { resolve(); return; }
      const url = URL.createObjectURL(blob);
      c.pendingUrl = url;
      c.pendingDone = resolve;
      const settle = () => {
        c.img.onload = c.img.onerror = null;
        if (c.pendingUrl === url) c.pendingUrl = null;
        if (c.pendingDone === resolve) c.pendingDone = null;
        if (!c.alive) { URL.revokeObjectURL(url); resolve(); return false; } // created, then cleaned up
        return true;
      };
      c.img.onload = () => {
        if (!settle()) return;
        if (c.url) URL.revokeObjectURL(c.url);
        c.url = url;
        c.shownT = ft;
        c.img.setAttribute('data-frame-t', ft.toFixed(3));
        c.tlabel.textContent = `${ft.toFixed(3)} s`;
        resolve();
      };
      c.img.onerror = () => {
        if (!settle()) return;
        URL.revokeObjectURL(url);
        if (c.url) c.img.src = c.url;
        c.note.hidden = false;
        c.note.textContent = 'frame could not be decoded';
        resolve();
      };
      c.img.src = url;
    });
  }

  scope.defer(() => { for (const c of cams) dropCamera(c); });

  return { el: camsEl, build: buildCameras, pump: () => { for (const c of cams) pumpCamera(c); } };
}
