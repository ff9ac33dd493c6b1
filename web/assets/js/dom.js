// DOM building: the h() element helper, fill(), and the small widgets every page uses (badges,
// key/value tables, panels, error cards).

import { isNum } from './format.js';

const PROPS = new Set(['value', 'checked', 'disabled', 'selected', 'indeterminate', 'hidden', 'multiple']);

/** Tiny element helper: h('div', {class: 'x', onclick: fn, 'data-testid': 'y'}, child, ...). */
export function h(tag, attrs, ...children) {
  const el = document.createElement(tag);
  if (attrs) {
    for (const [k, v] of Object.entries(attrs)) {
      if (v === undefined || v === null || v === false) continue;
      if (k === 'class') el.className = v;
      else if (k === 'style' && typeof v === 'object') Object.assign(el.style, v);
      else if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
      else if (PROPS.has(k)) el[k] = v;
      else el.setAttribute(k, v === true ? '' : String(v));
    }
  }
  append(el, children);
  return el;
}

/** Replace an element's children (arrays flattened, null/false skipped). */
export function fill(el, ...children) {
  el.replaceChildren();
  return append(el, children);
}

function append(el, children) {
  for (const c of children) {
    if (c === undefined || c === null || c === false) continue;
    if (Array.isArray(c)) append(el, c);
    else el.append(c instanceof Node ? c : String(c));
  }
  return el;
}

export function badge(text, cls = '', attrs = {}) {
  return h('span', { class: `badge ${cls}`.trim(), ...attrs }, text);
}

export function staleBadge(age) {
  if (!isNum(age)) return badge('no data', 'stale', { 'data-testid': 'stale' });
  if (age > 2) return badge(`stale ${age.toFixed(1)} s`, 'stale', { 'data-testid': 'stale' });
  return h('span', { class: 'age' }, `${age.toFixed(1)} s`);
}

export function kvTable(rows) {
  return h('table', { class: 'kv' },
    h('tbody', null, rows.filter(Boolean).map(([k, v]) => h('tr', null, h('th', null, k), h('td', null, v)))));
}

export function section(title, attrs, ...children) {
  return h('section', { class: 'panel', ...attrs }, h('h2', { class: 'panel-title' }, title), ...children);
}

/** An error card, always with the server's message: never a blank page. */
export function errorCard(title, err, ...extra) {
  const status = err && err.status ? `HTTP ${err.status}` : '';
  const kind = err && err.kind ? err.kind : '';
  return h('div', { class: 'card error-card', 'data-testid': 'error-card', role: 'alert' },
    h('div', { class: 'error-title' }, title, status || kind ? h('span', { class: 'error-kind' }, [status, kind].filter(Boolean).join(' · ')) : null),
    h('div', { class: 'error-message', 'data-testid': 'error-message' }, (err && err.message) || String(err)),
    ...extra);
}
