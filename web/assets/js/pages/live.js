// Page: live (/live): every robot on the bus (teleop and collector status, record buttons,
// camera previews) and the served policies, polled twice a second.

import { badge, errorCard, fill, h, kvTable, section, staleBadge } from '../dom.js';
import { enc, fmtBytes, fmtInt, fmtNum, fmtValue, isAbort, isNum } from '../format.js';
import { policiesTable } from '../policies.js';

function teleopView(tp, age) {
  if (!tp) return h('div', null, h('span', { class: 'muted' }, 'no teleop status '), staleBadge(age));
  const st = String(tp.state || 'unknown');
  const engaged = tp.engaged === true || (/engaged/i.test(st) && !/dis/i.test(st));
  const counters = tp.counters && typeof tp.counters === 'object' ? tp.counters : {};
  return h('div', { class: 'teleop', 'data-testid': 'teleop', 'data-engaged': String(engaged) },
    h('div', { class: 'status-line' },
      badge(st, engaged ? 'good' : 'info', { 'data-testid': 'teleop-state' }),
      /engaged/i.test(st) ? null : badge(engaged ? 'engaged' : 'not engaged', engaged ? 'good' : 'muted-badge', { 'data-testid': 'engaged' }),
      tp.recording ? badge('● REC', 'rec', { 'data-testid': 'teleop-recording' }) : badge('not recording', 'muted-badge', { 'data-testid': 'teleop-recording' }),
      tp.calibration_id ? badge(`calibrated ${fmtValue(tp.calibration_id)}`, 'info', { 'data-testid': 'calibration' }) : badge('uncalibrated', 'warn', { 'data-testid': 'calibration' }),
      staleBadge(age)),
    kvTable([
      ['input age', isNum(tp.input_age_ms) ? `${tp.input_age_ms.toFixed(0)} ms` : '—'],
      tp.message ? ['message', tp.message] : null,
    ]),
    h('div', { class: 'counters', 'data-testid': 'teleop-counters' }, Object.entries(counters).map(([k, v]) =>
      h('div', { class: `counter${v > 0 ? ' nonzero' : ''}`, 'data-counter': k }, h('span', { class: 'counter-v' }, fmtInt(v)), h('span', { class: 'counter-k' }, k.replace(/_/g, ' '))))));
}

function collectorView(c, age) {
  if (!c) return h('div', null, h('span', { class: 'muted' }, 'no collector status '), staleBadge(age));
  const cad = c.cadence && typeof c.cadence === 'object' ? Object.entries(c.cadence) : [];
  const topics = new Set([...Object.keys(c.queue_depths || {}), ...Object.keys(c.dropped || {})]);
  return h('div', { class: 'collector', 'data-testid': 'collector' },
    h('div', { class: 'status-line' },
      c.recording ? badge('● REC', 'rec', { 'data-testid': 'collector-recording' }) : badge('idle', 'muted-badge', { 'data-testid': 'collector-recording' }),
      c.dataset ? h('span', { class: 'mono' }, c.dataset) : null,
      c.episode_id ? h('span', { class: 'mono' }, c.episode_id) : null,
      h('span', { class: 'muted' }, `disk free ${fmtBytes(c.disk_free_bytes)}`),
      staleBadge(age)),
    c.last_error ? h('div', { class: 'bad-text' }, `last error: ${c.last_error}`) : null,
    cad.length ? h('table', { class: 'grid compact', 'data-testid': 'cadence-table' },
      h('thead', null, h('tr', null, h('th', null, 'topic'), h('th', { class: 'num' }, 'msgs'), h('th', { class: 'num' }, 'target'), h('th', { class: 'num' }, 'achieved'), h('th', { class: 'num' }, 'missing'), h('th', { class: 'num' }, 'worst gap ms'))),
      h('tbody', null, cad.map(([topic, v]) => {
        const low = isNum(v.achieved_hz) && isNum(v.target_hz) && v.target_hz > 0 && v.achieved_hz < 0.95 * v.target_hz;
        return h('tr', { class: low ? 'warn-row' : '' },
          h('td', { class: 'mono' }, topic), h('td', { class: 'num' }, fmtInt(v.messages)), h('td', { class: 'num' }, fmtNum(v.target_hz, 0)),
          h('td', { class: `num ${low ? 'warn-text' : ''}` }, fmtNum(v.achieved_hz, 1)), h('td', { class: `num ${v.missing > 0 ? 'warn-text' : ''}` }, fmtInt(v.missing)),
          h('td', { class: 'num' }, fmtNum(v.worst_gap_ms, 1)));
      }))) : h('div', { class: 'muted small' }, c.recording ? 'no cadence yet' : 'cadence appears while recording'),
    (c.cadence_flags || []).length ? h('ul', { class: 'cadence-flags' }, c.cadence_flags.map((f) => h('li', { class: 'warn-text' }, f))) : null,
    topics.size ? h('details', null, h('summary', null, 'queues / drops'), h('table', { class: 'grid compact' },
      h('thead', null, h('tr', null, h('th', null, 'topic'), h('th', { class: 'num' }, 'queue'), h('th', { class: 'num' }, 'dropped'))),
      h('tbody', null, [...topics].map((t) => h('tr', null, h('td', { class: 'mono' }, t), h('td', { class: 'num' }, fmtInt((c.queue_depths || {})[t])),
        h('td', { class: `num ${(c.dropped || {})[t] > 0 ? 'bad-text' : ''}` }, fmtInt((c.dropped || {})[t]))))))) : null);
}

export function pageLive(root, scope) {
  const statusEl = h('span', { class: 'poll-status muted' }, 'connecting…');
  const errEl = h('div');
  const robotsEl = h('div', { class: 'robots', 'data-testid': 'robots' });
  const polEl = h('div');
  const robots = new Map();
  root.append(h('div', { class: 'page live', 'data-testid': 'live-page' },
    h('div', { class: 'page-head' }, h('h1', null, 'Live'), statusEl), errEl, robotsEl,
    section('Served policies', { 'data-testid': 'live-policies' }, polEl)));

  function robotCard(name) {
    const teleopEl = h('div');
    const collEl = h('div');
    const camsEl = h('div', { class: 'live-cams' });
    const recMsg = h('span', { class: 'muted small', 'data-testid': 'record-result' });
    // the server's reason when it refuses (409 conflict / read_only, e.g. "teleop is not calibrated")
    const recErr = h('span', { class: 'record-error bad-text small', 'data-testid': 'record-error', role: 'alert', hidden: true });
    const rec = (action) => async (e) => {
      const b = e.currentTarget;
      b.disabled = true;
      recMsg.textContent = `${action}…`;
      recErr.hidden = true;
      recErr.textContent = '';
      try {
        const r = await scope.api(`/api/live/${enc(name)}/record`, { method: 'POST', body: { action } });
        recMsg.textContent = r && r.sent ? `${action} sent` : `${action}: not sent`;
      } catch (err) {
        if (isAbort(err) || !scope.alive) return;
        recMsg.textContent = `${action} refused`;
        recErr.textContent = err.message || String(err);
        recErr.title = [err.status ? `HTTP ${err.status}` : '', err.kind || ''].filter(Boolean).join(' · ');
        recErr.setAttribute('data-kind', err.kind || '');
        recErr.hidden = false;
      } finally {
        b.disabled = false;
      }
    };
    const el = h('section', { class: 'panel robot', 'data-testid': 'robot', 'data-robot': name },
      h('div', { class: 'panel-title row' }, h('h2', null, `robot ${name}`),
        h('button', { type: 'button', class: 'btn rec-btn', 'data-testid': 'record-start', onclick: rec('start') }, '● Start recording'),
        h('button', { type: 'button', class: 'btn', 'data-testid': 'record-stop', onclick: rec('stop') }, '■ Stop recording'), recMsg, recErr),
      h('div', { class: 'robot-grid' },
        h('div', null, h('h3', null, 'Teleop'), teleopEl),
        h('div', null, h('h3', null, 'Collector'), collEl)),
      h('h3', null, 'Cameras'), camsEl);
    return { el, teleopEl, collEl, camsEl, cams: new Map() };
  }

  /** The camera's fastest useful refresh (ms between requests): its rate, or 1/s when stale. */
  function liveInterval(cam) {
    if (isNum(cam.age_s) && cam.age_s > 1) return 1000;
    const hz = isNum(cam.hz) && cam.hz > 0 ? cam.hz : 30;
    return 1000 / hz;
  }

  /** A tile is gone (camera vanished, robot gone, page left): free its URLs, also one still decoding. */
  function dropLive(cam) {
    cam.alive = false;
    cam.img.onload = cam.img.onerror = null;
    if (cam.url) URL.revokeObjectURL(cam.url);
    cam.url = null;
    if (cam.pendingUrl) URL.revokeObjectURL(cam.pendingUrl);
    cam.pendingUrl = null;
    if (cam.pendingDone) { const done = cam.pendingDone; cam.pendingDone = null; done(); }
  }

  function liveCamera(robot, stream, info) {
    const img = h('img', { class: 'cam-img', 'data-testid': 'live-camera', 'data-stream': stream, alt: stream });
    const meta = h('span', { class: 'cam-t' });
    const note = h('div', { class: 'cam-note', hidden: true });
    const tile = h('figure', { class: 'cam' }, h('div', { class: 'cam-frame' }, img, note), h('figcaption', null, h('span', { class: 'cam-name' }, stream), meta));
    const cam = { tile, img, meta, note, url: null, pendingUrl: null, pendingDone: null, alive: true, hz: info && info.hz, age_s: info && info.age_s };
    const loop = async () => {
      if (!cam.alive || !scope.alive) return;
      const t0 = performance.now();
      let wait = 0;
      try {
        const res = await scope.api(`/api/live/${enc(robot)}/camera?stream=${enc(stream)}`, { raw: true });
        const blob = await res.blob();
        if (!cam.alive || !scope.alive) return;
        await new Promise((resolve) => {
          if (!cam.alive || !scope.alive) { resolve(); return; }
          const url = URL.createObjectURL(blob);
          cam.pendingUrl = url;
          cam.pendingDone = resolve;
          const settle = () => {
            img.onload = img.onerror = null;
            if (cam.pendingUrl === url) cam.pendingUrl = null;
            if (cam.pendingDone === resolve) cam.pendingDone = null;
            if (!cam.alive) { URL.revokeObjectURL(url); resolve(); return false; } // created, then cleaned up
            return true;
          };
          img.onload = () => { if (!settle()) return; if (cam.url) URL.revokeObjectURL(cam.url); cam.url = url; resolve(); };
          img.onerror = () => { if (!settle()) return; URL.revokeObjectURL(url); resolve(); };
          img.src = url;
        });
        if (!cam.alive) return;
        note.hidden = true;
        // never faster than the camera publishes (1/s when it is stale)
        wait = Math.max(0, liveInterval(cam) - (performance.now() - t0));
      } catch (e) {
        if (isAbort(e) || !cam.alive) return;
        note.hidden = false;
        note.textContent = e.status === 404 ? 'no frame yet' : `error: ${e.message}`;
        wait = 1000;
      }
      if (cam.alive) scope.later(loop, wait);
    };
    loop();
    return cam;
  }

  function render(d) {
    const list = Array.isArray(d && d.robots) ? d.robots : [];
    const seen = new Set();
    for (const r of list) {
      const name = String(r.robot);
      seen.add(name);
      let card = robots.get(name);
      if (!card) { card = robotCard(name); robots.set(name, card); robotsEl.append(card.el); }
      fill(card.teleopEl, teleopView(r.teleop, r.teleop_age_s));
      fill(card.collEl, collectorView(r.collector, r.collector_age_s));
      const streams = new Set();
      for (const c of Array.isArray(r.cameras) ? r.cameras : []) {
        streams.add(c.stream);
        let cam = card.cams.get(c.stream);
        if (!cam) { cam = liveCamera(name, c.stream, c); card.cams.set(c.stream, cam); card.camsEl.append(cam.tile); }
        cam.hz = c.hz;
        cam.age_s = c.age_s;
        fill(cam.meta, `${fmtNum(c.hz, 1)} Hz `, staleBadge(c.age_s));
      }
      for (const [s, cam] of card.cams) if (!streams.has(s)) { dropLive(cam); cam.tile.remove(); card.cams.delete(s); }
      if (!card.cams.size && !card.camsEl.querySelector('.muted')) card.camsEl.append(h('div', { class: 'muted' }, 'no camera seen'));
      else if (card.cams.size) for (const m of card.camsEl.querySelectorAll(':scope > .muted')) m.remove();
    }
    for (const [name, card] of robots) {
      if (seen.has(name)) continue;
      for (const cam of card.cams.values()) dropLive(cam);
      card.el.remove();
      robots.delete(name);
    }
    if (!list.length && !robotsEl.querySelector('.empty')) robotsEl.append(h('div', { class: 'muted empty panel', 'data-testid': 'no-robots' }, 'No robot seen on the bus yet (teleop, collector or cameras).'));
    else if (list.length) for (const m of robotsEl.querySelectorAll('.empty')) m.remove();
    fill(polEl, policiesTable(d && d.policies));
  }

  async function poll() {
    try {
      const d = await scope.api('/api/live');
      if (!scope.alive) return;
      render(d);
      fill(errEl);
      statusEl.textContent = `updated ${new Date().toLocaleTimeString()}`;
    } catch (e) {
      if (isAbort(e) || !scope.alive || e.status === 401) return;
      statusEl.textContent = 'live status unavailable';
      fill(errEl, errorCard('Live status failed', e));
    }
    scope.later(poll, 500);
  }
  scope.defer(() => {
    for (const card of robots.values()) for (const cam of card.cams.values()) dropLive(cam);
  });
  poll();
}
