// The episode view's header (back link, title, dataset, flag badges) and its facts panel
// (robot, start, rates, channels, cadence, salvage, and how to open the file in Foxglove or
// Rerun).

import { badge, fill, h, kvTable, section } from '../dom.js';
import { rowFlags } from '../episode-fields.js';
import { fmtBytes, fmtInt, fmtNum, fmtStart, fmtValue } from '../format.js';

/** The header; render(summary) shows a summary's flags (the curation panel's replies update them). */
export function makeHeader(ep, back, dataset, id) {
  const flagsEl = h('span', { class: 'ep-flags' });
  const el = h('div', { class: 'ep-head' }, back, h('h1', { class: 'ep-title', 'data-testid': 'episode-title' }, ep.id || id), h('span', { class: 'muted' }, ep.dataset || dataset), flagsEl);

  function renderHead(s) {
    const f = [...rowFlags(s)];
    fill(flagsEl,
      f.map((x) => badge(x, `flag flag-${x}`, { 'data-testid': 'flag' })),
      s.error ? badge('unreadable', 'bad', { title: s.error }) : null);
  }

  return { el, render: renderHead };
}

/** Where the raw file is and how a 3D viewer opens it: the arm's `tf/tcp`, `tf/target` and
 * `tf/controller` transforms and the cameras' extrinsics place everything under `base`. */
function viewerNote(ep, base) {
  if (ep.incomplete || ep.error) return null;
  const name = `${ep.id}.mcap`;
  return h('details', { 'data-testid': 'open-in-viewer' }, h('summary', null, 'Open in Foxglove / Rerun'),
    h('p', null, h('a', { href: `${base}/raw.mcap`, download: name, 'data-testid': 'download-raw' }, `Download ${name}`),
      ` (${fmtBytes(ep.bytes)}, the raw recording).`),
    h('ul', { class: 'viewer-note' },
      h('li', null, 'Foxglove: Open local file, then a 3D panel with display frame ', h('code', null, 'base'),
        ': the TCP, the commanded target, the VR controller and both cameras move with the arm.'),
      h('li', null, 'Rerun: ', h('code', null, `rerun ${name}`), ', or ', h('code', null, `rerun mcap convert ${name} -o ${ep.id}.rrd`), '.')));
}

/** The facts panel beside the player; `base` is the episode's API path. */
export function infoPanel(ep, base) {
  const rows = [
    ['robot', ep.robot || '—'],
    ['start', fmtStart(ep.start_utc)],
    ['duration', `${fmtNum(ep.duration_s, 3)} s`],
    ['frames', fmtInt(ep.frames)],
    ['size', fmtBytes(ep.bytes)],
    ['rate', `${fmtNum(ep.achieved_hz, 1)} of ${fmtNum(ep.target_hz, 0)} Hz`],
    ['drops', fmtInt(ep.drops)],
    ['skew p95', `${fmtNum(ep.skew_ms, 1)} ms`],
    ['operator', ep.operator || '—'],
    ['calibration', ep.calibration_id ? fmtValue(ep.calibration_id) : '—'],
    ['source', ep.source || '—'],
    ['derived', (ep.derived_rates_hz || []).length ? ep.derived_rates_hz.map((r) => `${r} Hz`).join(', ') : '—'],
    ep.incomplete ? ['incomplete', badge('salvaged / incomplete', 'warn')] : null,
    ep.error ? ['error', h('span', { class: 'bad-text' }, ep.error)] : null,
  ];
  const channels = Array.isArray(ep.channels) ? ep.channels : [];
  return section('Episode', { class: 'panel info', 'data-testid': 'episode-info' },
    kvTable(rows),
    (ep.cadence_flags || []).length ? h('ul', { class: 'cadence-flags' }, ep.cadence_flags.map((f) => h('li', { class: 'warn-text' }, f))) : null,
    channels.length ? h('details', null, h('summary', null, `Channels (${channels.length})`),
      h('table', { class: 'grid compact' },
        h('thead', null, h('tr', null, h('th', null, 'topic'), h('th', { class: 'num' }, 'msgs'), h('th', { class: 'num' }, 'Hz'), h('th', null, 'schema'))),
        h('tbody', null, channels.map((c) => h('tr', null, h('td', { class: 'mono' }, c.topic), h('td', { class: 'num' }, fmtInt(c.messages)), h('td', { class: 'num' }, fmtNum(c.hz, 1)), h('td', { class: 'muted' }, c.schema || '')))))) : null,
    ep.cadence ? h('details', null, h('summary', null, 'Cadence (sidecar)'), h('pre', { class: 'json' }, JSON.stringify(ep.cadence, null, 1))) : null,
    ep.salvage ? h('details', null, h('summary', null, 'Salvage'), h('pre', { class: 'json' }, JSON.stringify(ep.salvage, null, 1))) : null,
    viewerNote(ep, base));
}
