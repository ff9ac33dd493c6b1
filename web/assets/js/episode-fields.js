// What the episode list and the episode view share about an episode summary: its flags, its
// link, the list's columns and their sort order, and the duration histogram.

import { badge, h } from './dom.js';
import { enc, fmtDur, fmtInt, fmtNum, fmtStart, isNum } from './format.js';
import { indexAt, niceStep } from './plot.js';

export const KNOWN_FLAGS = ['still', 'jerky', 'short', 'low_rate', 'incomplete', 'excluded', 'unreadable'];
export const FLAG_MODES = ['any', 'only', 'hide'];

export function rowFlags(r) {
  const f = new Set(Array.isArray(r.flags) ? r.flags : []);
  if (r.incomplete) f.add('incomplete');
  if (r.excluded) f.add('excluded');
  if (r.error) f.add('unreadable');
  return f;
}

export const rowKey = (r) => `${r.dataset}/${r.id}`;
export const episodeHref = (dataset, id, extra = '') => `/episodes/${enc(dataset)}/${enc(id)}${extra}`;

function successText(s) {
  return s === true ? 'yes' : s === false ? 'no' : '—';
}

export const COLUMNS = [
  { key: 'date', label: 'Start (UTC)', get: (r) => r.start_utc || r.date || '', cell: (r) => fmtStart(r.start_utc || r.date) },
  { key: 'id', label: 'Episode', get: (r) => r.id, cell: (r) => h('a', { href: episodeHref(r.dataset, r.id), class: 'ep-link' }, r.id) },
  { key: 'dataset', label: 'Dataset', get: (r) => r.dataset },
  { key: 'duration_s', label: 'Dur', num: true, get: (r) => r.duration_s, cell: (r) => fmtDur(r.duration_s) },
  { key: 'frames', label: 'Frames', num: true, get: (r) => r.frames, cell: (r) => fmtInt(r.frames) },
  {
    key: 'achieved_hz', label: 'Rate Hz', num: true, get: (r) => r.achieved_hz,
    cell: (r) => {
      const low = isNum(r.achieved_hz) && isNum(r.target_hz) && r.achieved_hz < 0.95 * r.target_hz;
      return h('span', { class: low ? 'warn-text' : '' }, `${fmtNum(r.achieved_hz, 1)}${isNum(r.target_hz) ? ` / ${fmtNum(r.target_hz, 0)}` : ''}`);
    },
  },
  { key: 'drops', label: 'Drops', num: true, get: (r) => r.drops, cell: (r) => h('span', { class: r.drops > 0 ? 'warn-text' : '' }, fmtInt(r.drops)) },
  { key: 'skew_ms', label: 'Skew ms', num: true, get: (r) => r.skew_ms, cell: (r) => fmtNum(r.skew_ms, 1) },
  { key: 'tags', label: 'Tags', get: (r) => (r.tags || []).join(','), cell: (r) => (r.tags || []).map((t) => h('span', { class: 'chip small' }, t)) },
  { key: 'success', label: 'Success', get: (r) => (r.success === true ? 2 : r.success === false ? 1 : null), cell: (r) => h('span', { class: `succ succ-${successText(r.success)}` }, successText(r.success)) },
  { key: 'incomplete', label: 'Incompl.', get: (r) => (r.incomplete ? 1 : 0), cell: (r) => (r.incomplete ? badge('incomplete', 'warn') : '') },
  { key: 'excluded', label: 'Excl.', get: (r) => (r.excluded ? 1 : 0), cell: (r) => (r.excluded ? badge('excluded', 'muted-badge') : '') },
  {
    key: 'flags', label: 'Flags', get: (r) => rowFlags(r).size,
    cell: (r) => [...rowFlags(r)].filter((f) => f !== 'incomplete' && f !== 'excluded')
      .map((f) => badge(f, `flag flag-${f}`, { 'data-testid': 'flag', title: f === 'unreadable' ? r.error : (r.cadence_flags || []).join('\n') })),
  },
];

export function compareBy(col, dir) {
  return (a, b) => {
    const va = col.get(a);
    const vb = col.get(b);
    const na = va === null || va === undefined || (typeof va === 'number' && Number.isNaN(va));
    const nb = vb === null || vb === undefined || (typeof vb === 'number' && Number.isNaN(vb));
    if (na && nb) return rowKey(a).localeCompare(rowKey(b));
    if (na) return 1; // unknown values last in either direction
    if (nb) return -1;
    let c = typeof va === 'number' && typeof vb === 'number' ? va - vb : String(va).localeCompare(String(vb));
    if (c === 0) c = rowKey(a).localeCompare(rowKey(b));
    return c * dir;
  };
}

export function histogramOf(rows, serverEdges) {
  const durs = rows.map((r) => r.duration_s).filter(isNum);
  const maxD = durs.length ? Math.max(...durs) : 0;
  let edges = Array.isArray(serverEdges) && serverEdges.length >= 2 && serverEdges.every(isNum) ? serverEdges.slice() : null;
  if (!edges) {
    const step = niceStep(Math.max(maxD, 1), 12);
    edges = [0];
    while (edges[edges.length - 1] <= maxD) edges.push(edges.length * step);
  } else {
    const step = edges[edges.length - 1] - edges[edges.length - 2] || 1;
    while (edges[edges.length - 1] <= maxD && edges.length < 500) edges.push(edges[edges.length - 1] + step);
  }
  const counts = new Array(edges.length - 1).fill(0);
  for (const d of durs) {
    let i = indexAt(edges, d);
    if (i >= counts.length) i = counts.length - 1;
    if (i >= 0) counts[i]++;
  }
  return { edges, counts };
}
