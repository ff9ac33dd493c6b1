// taco web — the dashboard's browser front end.
// Plain ES module: no libraries, no build step, no external requests (works offline).
// The HTTP API it talks to is described in the web crate's contract (GET /api/...).

/* ======================================================================== *
 * Small helpers
 * ======================================================================== */

const PROPS = new Set(['value', 'checked', 'disabled', 'selected', 'indeterminate', 'hidden', 'multiple']);

/** Tiny element helper: h('div', {class: 'x', onclick: fn, 'data-testid': 'y'}, child, ...). */
function h(tag, attrs, ...children) {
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
function fill(el, ...children) {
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

const enc = encodeURIComponent;
const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));
const isNum = (v) => typeof v === 'number' && Number.isFinite(v);
const isAbort = (e) => !!e && e.name === 'AbortError';

function fmtNum(v, digits = 2) {
  return isNum(v) ? v.toFixed(digits) : '—';
}

function fmtInt(v) {
  return isNum(v) ? Math.round(v).toLocaleString('en-US') : '—';
}

function fmtDur(s) {
  if (!isNum(s)) return '—';
  if (s < 60) return `${s.toFixed(1)} s`;
  const m = Math.floor(s / 60);
  const rest = s - m * 60;
  if (m < 60) return `${m}:${rest.toFixed(0).padStart(2, '0')}`;
  return `${Math.floor(m / 60)}h${String(m % 60).padStart(2, '0')}`;
}

function fmtBytes(b) {
  if (!isNum(b)) return '—';
  const units = ['B', 'kB', 'MB', 'GB', 'TB'];
  let i = 0;
  while (b >= 1000 && i < units.length - 1) { b /= 1000; i++; }
  return `${b.toFixed(i === 0 ? 0 : b < 10 ? 2 : 1)} ${units[i]}`;
}

function fmtStart(utc) {
  if (!utc) return '—';
  return String(utc).replace('T', ' ').replace(/Z$/, '');
}

function fmtValue(v) {
  if (v === null || v === undefined) return '—';
  if (typeof v === 'number') {
    if (!Number.isFinite(v)) return String(v);
    if (Number.isInteger(v)) return String(v);
    const a = Math.abs(v);
    return a !== 0 && (a < 1e-3 || a >= 1e5) ? v.toExponential(2) : v.toPrecision(4);
  }
  if (typeof v === 'boolean') return v ? 'yes' : 'no';
  if (typeof v === 'object') return JSON.stringify(v);
  return String(v);
}

function countOf(v) {
  if (Array.isArray(v)) return v.length;
  if (v && typeof v === 'object') return Object.keys(v).length;
  return v;
}

function badge(text, cls = '', attrs = {}) {
  return h('span', { class: `badge ${cls}`.trim(), ...attrs }, text);
}

function staleBadge(age) {
  if (!isNum(age)) return badge('no data', 'stale', { 'data-testid': 'stale' });
  if (age > 2) return badge(`stale ${age.toFixed(1)} s`, 'stale', { 'data-testid': 'stale' });
  return h('span', { class: 'age' }, `${age.toFixed(1)} s`);
}

function kvTable(rows) {
  return h('table', { class: 'kv' },
    h('tbody', null, rows.filter(Boolean).map(([k, v]) => h('tr', null, h('th', null, k), h('td', null, v)))));
}

function section(title, attrs, ...children) {
  return h('section', { class: 'panel', ...attrs }, h('h2', { class: 'panel-title' }, title), ...children);
}

/** An error card, always with the server's message: never a blank page. */
function errorCard(title, err, ...extra) {
  const status = err && err.status ? `HTTP ${err.status}` : '';
  const kind = err && err.kind ? err.kind : '';
  return h('div', { class: 'card error-card', 'data-testid': 'error-card', role: 'alert' },
    h('div', { class: 'error-title' }, title, status || kind ? h('span', { class: 'error-kind' }, [status, kind].filter(Boolean).join(' · ')) : null),
    h('div', { class: 'error-message', 'data-testid': 'error-message' }, (err && err.message) || String(err)),
    ...extra);
}

/* ======================================================================== *
 * Auth + the one fetch wrapper
 * ======================================================================== */

const TOKEN_KEY = 'taco-token';

function metaToken() {
  const m = document.querySelector('meta[name="taco-token"]');
  const v = m ? (m.getAttribute('content') || '').trim() : '';
  return v && v !== '{{TOKEN}}' ? v : '';
}

function storedToken() {
  try { return localStorage.getItem(TOKEN_KEY) || ''; } catch { return ''; }
}

function authToken() {
  return metaToken() || storedToken();
}

class ApiError extends Error {
  constructor(message, status, kind) {
    super(message);
    this.name = 'ApiError';
    this.status = status;
    this.kind = kind;
  }
}

/**
 * fetch() with the Authorization header, JSON bodies and the server's error shape.
 * opts: method, body (JSON-encoded), signal, raw (return the Response), auth (false: no header),
 * noLogin (a 401 does not open the login form).
 */
async function api(path, opts = {}) {
  const headers = {};
  const token = opts.auth === false ? '' : authToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  const init = { method: opts.method || 'GET', headers, signal: opts.signal, credentials: 'same-origin' };
  if (opts.body !== undefined) {
    headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(opts.body);
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (e) {
    if (isAbort(e)) throw e;
    throw new ApiError(`network error: ${e && e.message ? e.message : e}`, 0, 'network');
  }
  if (!res.ok) {
    let message = '';
    let kind;
    try {
      const text = await res.text();
      try {
        const j = JSON.parse(text);
        message = j && j.error ? String(j.error) : '';
        kind = j && j.kind;
      } catch {
        message = text.slice(0, 300);
      }
    } catch (e) {
      if (isAbort(e)) throw e;
    }
    const err = new ApiError(message || `${res.status} ${res.statusText || 'error'}`, res.status, kind);
    if (res.status === 401 && !opts.noLogin) showLogin(err);
    throw err;
  }
  if (opts.raw) return res;
  if (res.status === 204) return null;
  const text = await res.text();
  if (!text) return null;
  try {
    return JSON.parse(text);
  } catch {
    throw new ApiError(`bad JSON from ${path}`, res.status, 'internal');
  }
}

let loginShown = false;

function showLogin(err) {
  if (loginShown) return;
  loginShown = true;
  teardownPage();
  const hadToken = !!storedToken() && !metaToken();
  const input = h('input', { type: 'password', 'data-testid': 'login-token', placeholder: 'access token', autocomplete: 'current-password', spellcheck: 'false' });
  const msg = h('div', { class: 'login-msg', 'data-testid': 'login-msg' },
    hadToken ? 'The stored token was refused; give the current one.' : 'This server needs its access token (printed by `taco web`).');
  const button = h('button', { type: 'submit', class: 'btn primary', 'data-testid': 'login-submit' }, 'Sign in');
  const form = h('form', {
    class: 'card login', 'data-testid': 'login',
    onsubmit: async (e) => {
      e.preventDefault();
      const token = input.value.trim();
      if (!token) return;
      button.disabled = true;
      try {
        await api('/api/login', { method: 'POST', body: { token }, auth: false, noLogin: true });
        try { localStorage.setItem(TOKEN_KEY, token); } catch { /* private mode: the cookie still works */ }
        location.reload();
      } catch (e2) {
        msg.textContent = e2.status === 401 || e2.status === 403 ? 'Wrong token.' : e2.message;
        msg.classList.add('bad');
        button.disabled = false;
      }
    },
  }, h('h2', null, 'Sign in to taco web'), msg, input, button,
  err && err.message ? h('div', { class: 'muted small' }, `server said: ${err.message}`) : null);
  fill(mainEl(), form);
  input.focus();
}

/* ======================================================================== *
 * Router (History API) and page scopes
 * ======================================================================== */

const state = { info: null, lastBrowserSearch: '' };
let currentScope = null;

function mainEl() {
  return document.getElementById('main');
}

/** Everything a page starts (fetches, timers, listeners) ends when the page is left. */
function makeScope() {
  const ac = new AbortController();
  const timers = new Set();
  const cleanups = [];
  const scope = {
    alive: true,
    signal: ac.signal,
    api: (path, opts = {}) => api(path, { ...opts, signal: ac.signal }),
    later(fn, ms) {
      const id = setTimeout(() => { timers.delete(id); if (scope.alive) fn(); }, ms);
      timers.add(id);
      return id;
    },
    cancel(id) { clearTimeout(id); timers.delete(id); },
    on(target, ev, fn, opt) {
      target.addEventListener(ev, fn, opt);
      cleanups.push(() => target.removeEventListener(ev, fn, opt));
    },
    defer(fn) { cleanups.push(fn); },
    close() {
      if (!scope.alive) return;
      scope.alive = false;
      ac.abort();
      for (const id of timers) clearTimeout(id);
      timers.clear();
      for (const fn of cleanups.splice(0)) { try { fn(); } catch { /* ignore */ } }
    },
  };
  return scope;
}

function teardownPage() {
  if (currentScope) currentScope.close();
  currentScope = null;
}

function navigate(url, replace = false) {
  if (replace) history.replaceState(null, '', url);
  else if (url !== location.pathname + location.search) history.pushState(null, '', url);
  route();
  window.scrollTo(0, 0);
}

function route() {
  if (loginShown) return;
  teardownPage();
  const scope = makeScope();
  currentScope = scope;
  const root = mainEl();
  fill(root);
  const path = location.pathname.replace(/\/+$/, '') || '/';
  let m;
  let name = '';
  try {
    if (path === '/' || path === '/index.html') { name = 'episodes'; pageBrowser(root, scope); }
    else if ((m = path.match(/^\/episodes\/([^/]+)\/([^/]+)$/))) { name = 'episodes'; pageEpisode(root, scope, decodeURIComponent(m[1]), decodeURIComponent(m[2])); }
    else if (path === '/live') { name = 'live'; pageLive(root, scope); }
    else if (path === '/training') { name = 'training'; pageTraining(root, scope); }
    else root.append(errorCard('Not found', { message: `There is no page at ${path}.` }, h('a', { href: '/' }, '← Episodes')));
  } catch (e) {
    fill(root, errorCard('This page failed', e));
  }
  for (const a of document.querySelectorAll('.nav a[data-route]')) a.classList.toggle('active', a.dataset.route === name);
  document.title = `taco web — ${name || 'not found'}`;
}

function onLinkClick(e) {
  if (e.defaultPrevented || e.button !== 0 || e.metaKey || e.ctrlKey || e.shiftKey || e.altKey) return;
  const a = e.target.closest && e.target.closest('a[href]');
  if (!a || a.target || a.hasAttribute('download')) return;
  const url = new URL(a.href, location.href);
  if (url.origin !== location.origin || url.pathname.startsWith('/api/') || url.pathname.startsWith('/assets/')) return;
  e.preventDefault();
  navigate(url.pathname + url.search);
}

function renderServerInfo() {
  const el = document.getElementById('server-info');
  if (!el) return;
  const i = state.info;
  if (!i) { fill(el, state.infoError ? badge('server info unavailable', 'warn', { title: state.infoError.message }) : ''); return; }
  fill(el, 
    i.read_only ? badge('read-only', 'warn', { title: 'curation edits are refused by this server' }) : null,
    i.remote ? badge('remote', 'info') : null,
    h('span', { class: 'muted' }, `v${i.version || '?'}`),
    Array.isArray(i.datasets) && i.datasets.length ? h('span', { class: 'muted' }, i.datasets.join(', ')) : null,
  );
}

/* ======================================================================== *
 * Canvas plotting: one line-plot function for episode plots, loss curves, histogram
 * ======================================================================== */

const PAD = { l: 52, r: 12, t: 8, b: 20 };
const PALETTE = ['#4ea1ff', '#ff7a59', '#4fd18b', '#f5c542', '#c77dff', '#3fd0d4', '#ff5fa2', '#a3e635',
  '#f59e0b', '#93c5fd', '#f472b6', '#34d399', '#e879f9', '#fb923c', '#94a3b8', '#facc15'];
const CURSOR_COLOR = '#ffdd57';

/** Size a canvas to its CSS box times devicePixelRatio; returns a context in CSS pixels. */
function sizeCanvas(canvas) {
  const w = canvas.clientWidth;
  const ht = canvas.clientHeight;
  if (!w || !ht) return null;
  const dpr = window.devicePixelRatio || 1;
  const W = Math.round(w * dpr);
  const H = Math.round(ht * dpr);
  if (canvas.width !== W) canvas.width = W;
  if (canvas.height !== H) canvas.height = H;
  const ctx = canvas.getContext('2d');
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, ht);
  return { ctx, w, h: ht };
}

function niceStep(span, n) {
  const raw = span / Math.max(1, n);
  const mag = 10 ** Math.floor(Math.log10(raw));
  const f = raw / mag;
  return (f < 1.5 ? 1 : f < 3 ? 2 : f < 7 ? 5 : 10) * mag;
}

function niceTicks(lo, hi, n, minStep = 0) {
  const span = hi - lo;
  if (!(span > 0) || !Number.isFinite(span)) return { ticks: [lo], step: 1 };
  const step = Math.max(minStep, niceStep(span, n));
  const first = Math.ceil(lo / step - 1e-9);
  const ticks = [];
  for (let i = first; i * step <= hi + step * 1e-9 && ticks.length < 50; i++) ticks.push(Math.abs(i * step) < step * 1e-9 ? 0 : i * step);
  return { ticks, step };
}

function fmtTick(v, step) {
  const a = Math.abs(v);
  if (a >= 1e4) return a >= 1e6 ? `${(v / 1e6).toPrecision(3)}M` : `${+(v / 1e3).toPrecision(3)}k`;
  const d = clamp(-Math.floor(Math.log10(step) + 1e-9), 0, 6);
  return v.toFixed(d);
}

function extent(series, x0, x1, bars) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const s of series) {
    const { x, y } = s;
    const n = bars ? y.length : Math.min(x.length, y.length);
    for (let i = 0; i < n; i++) {
      const v = y[i];
      if (v === null || v === undefined || !Number.isFinite(v)) continue;
      if (!bars && x0 !== undefined && (x[i] < x0 || x[i] > x1)) continue;
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    }
  }
  return [lo, hi];
}

function xExtent(series) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const s of series) {
    for (const v of s.x) { if (Number.isFinite(v)) { if (v < lo) lo = v; if (v > hi) hi = v; } }
  }
  return [lo, hi];
}

/** A polyline with gaps at null values, reduced to min/max per pixel column (thousands of points). */
function drawLine(ctx, s, X, Y) {
  const { x, y } = s;
  const n = Math.min(x.length, y.length);
  ctx.beginPath();
  ctx.strokeStyle = s.color;
  ctx.lineWidth = s.width || 1.25;
  let col = null;
  let colX = 0;
  let first = 0;
  let lo = 0;
  let hi = 0;
  let last = 0;
  let pen = false;
  let lone = null;
  const flush = () => {
    if (col === null) return;
    if (!pen) { ctx.moveTo(colX, first); pen = true; lone = [colX, first]; } else { ctx.lineTo(colX, first); lone = null; }
    if (hi !== lo) { ctx.lineTo(colX, lo); ctx.lineTo(colX, hi); lone = null; }
    if (last !== first) { ctx.lineTo(colX, last); lone = null; }
    col = null;
  };
  const dots = [];
  for (let i = 0; i < n; i++) {
    const v = y[i];
    const xv = x[i];
    if (v === null || v === undefined || !Number.isFinite(v) || !Number.isFinite(xv)) {
      flush();
      if (lone) dots.push(lone);
      pen = false;
      lone = null;
      continue;
    }
    const px = X(xv);
    const py = Y(v);
    const c = Math.floor(px);
    if (c === col) {
      if (py < lo) lo = py;
      if (py > hi) hi = py;
      last = py;
      continue;
    }
    flush();
    col = c; colX = px; first = lo = hi = last = py;
  }
  flush();
  if (lone) dots.push(lone);
  ctx.stroke();
  // A sample between two gaps would be invisible as a line: draw it as a dot.
  ctx.fillStyle = s.color;
  for (const [dx, dy] of dots) ctx.fillRect(dx - 1, dy - 1, 2, 2);
}

function drawBars(ctx, s, X, Y) {
  const { x: edges, y: counts } = s;
  ctx.fillStyle = s.fill || `${s.color}99`;
  ctx.strokeStyle = s.color;
  ctx.lineWidth = 1;
  for (let i = 0; i < counts.length && i + 1 < edges.length; i++) {
    const c = counts[i];
    if (!isNum(c) || c <= 0) continue;
    const xa = X(edges[i]) + 0.5;
    const xb = X(edges[i + 1]) - 0.5;
    const top = Y(c);
    const base = Y(0);
    ctx.fillRect(xa, top, Math.max(1, xb - xa), base - top);
    ctx.strokeRect(xa, top, Math.max(1, xb - xa), base - top);
  }
}

/**
 * The one line-plot function. o: {series: [{x, y, color, hidden, kind: 'line'|'bars'}],
 * xRange, yRange, xFmt, yFmt, pad, empty}. Returns the transform used (for cursors and seeking).
 */
function linePlot(canvas, o) {
  const sz = sizeCanvas(canvas);
  if (!sz) return null;
  const { ctx, w, h: H } = sz;
  const pad = { ...PAD, ...(o.pad || {}) };
  const rect = { x: pad.l, y: pad.t, w: Math.max(1, w - pad.l - pad.r), h: Math.max(1, H - pad.t - pad.b) };
  const series = (o.series || []).filter((s) => !s.hidden);
  const bars = series.some((s) => s.kind === 'bars');
  let [x0, x1] = o.xRange || xExtent(series);
  if (!Number.isFinite(x0) || !Number.isFinite(x1)) { x0 = 0; x1 = 1; }
  if (!(x1 > x0)) x1 = x0 + 1;
  let [y0, y1] = o.yRange || extent(series, x0, x1, bars);
  if (!Number.isFinite(y0) || !Number.isFinite(y1)) { y0 = 0; y1 = 1; }
  if (bars) y0 = Math.min(0, y0);
  if (y1 - y0 < 1e-12) { const d = Math.abs(y0) * 0.1 || 0.5; y0 -= d; y1 += d; } else if (!o.yRange) {
    const m = (y1 - y0) * 0.06; y1 += m; if (!bars || y0 < 0) y0 -= m;
  }
  const X = (v) => rect.x + ((v - x0) / (x1 - x0)) * rect.w;
  const Y = (v) => rect.y + rect.h - ((v - y0) / (y1 - y0)) * rect.h;

  ctx.font = '10px ui-monospace, SFMono-Regular, Menlo, Consolas, monospace';
  ctx.lineWidth = 1;
  // grid and ticks
  const yt = niceTicks(y0, y1, Math.max(2, Math.floor(rect.h / 26)), o.yInt ? 1 : 0);
  ctx.textAlign = 'right';
  ctx.textBaseline = 'middle';
  for (const v of yt.ticks) {
    const py = Math.round(Y(v)) + 0.5;
    ctx.strokeStyle = v === 0 ? 'rgba(255,255,255,0.16)' : 'rgba(255,255,255,0.06)';
    ctx.beginPath(); ctx.moveTo(rect.x, py); ctx.lineTo(rect.x + rect.w, py); ctx.stroke();
    ctx.fillStyle = '#7d8699';
    ctx.fillText((o.yFmt || fmtTick)(v, yt.step), rect.x - 4, py);
  }
  const xt = niceTicks(x0, x1, Math.max(2, Math.floor(rect.w / 70)), o.xInt ? 1 : 0);
  ctx.textAlign = 'center';
  ctx.textBaseline = 'top';
  for (const v of xt.ticks) {
    const px = Math.round(X(v)) + 0.5;
    ctx.strokeStyle = 'rgba(255,255,255,0.06)';
    ctx.beginPath(); ctx.moveTo(px, rect.y); ctx.lineTo(px, rect.y + rect.h); ctx.stroke();
    ctx.fillStyle = '#7d8699';
    ctx.fillText((o.xFmt || fmtTick)(v, xt.step), px, rect.y + rect.h + 4);
  }
  ctx.strokeStyle = 'rgba(255,255,255,0.14)';
  ctx.strokeRect(rect.x + 0.5, rect.y + 0.5, rect.w - 1, rect.h - 1);

  ctx.save();
  ctx.beginPath();
  ctx.rect(rect.x, rect.y, rect.w, rect.h);
  ctx.clip();
  for (const s of series) {
    if (s.kind === 'bars') drawBars(ctx, s, X, Y);
    else drawLine(ctx, s, X, Y);
  }
  ctx.restore();
  if (o.empty || !series.length) {
    ctx.fillStyle = '#7d8699';
    ctx.textAlign = 'center';
    ctx.textBaseline = 'middle';
    ctx.fillText(o.empty || 'no data', rect.x + rect.w / 2, rect.y + rect.h / 2);
  }
  return { rect, w, h: H, x0, x1, y0, y1, X, Y, toX: (px) => x0 + ((px - rect.x) / rect.w) * (x1 - x0) };
}

/** The cursor overlay, sized from the last base draw (no layout read per animation frame). */
function drawCursor(canvas, tr, t) {
  if (!tr) return;
  const dpr = window.devicePixelRatio || 1;
  const W = Math.round(tr.w * dpr);
  const H = Math.round(tr.h * dpr);
  if (canvas.width !== W) canvas.width = W;
  if (canvas.height !== H) canvas.height = H;
  const ctx = canvas.getContext('2d');
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, tr.w, tr.h);
  if (!isNum(t)) return;
  const px = Math.round(tr.X(clamp(t, tr.x0, tr.x1))) + 0.5;
  ctx.strokeStyle = CURSOR_COLOR;
  ctx.lineWidth = 1;
  ctx.beginPath();
  ctx.moveTo(px, tr.rect.y);
  ctx.lineTo(px, tr.rect.y + tr.rect.h);
  ctx.stroke();
}

/** Last index i with xs[i] <= t (xs sorted), or -1. */
function indexAt(xs, t) {
  let lo = 0;
  let hi = xs.length - 1;
  if (hi < 0 || xs[0] > t) return -1;
  while (lo < hi) {
    const mid = (lo + hi + 1) >> 1;
    if (xs[mid] <= t) lo = mid; else hi = mid - 1;
  }
  return lo;
}

/**
 * A plot widget: title, clickable legend (toggle lines), base canvas + cursor overlay,
 * optional click/drag seeking. Exposes the cursor as data-cursor-t (s, 3 decimals).
 */
function makePlot(o) {
  const prep = (list) => list.map((s, i) => ({ kind: 'line', color: PALETTE[i % PALETTE.length], ...s }));
  let series = prep(o.series);
  const base = h('canvas', { class: 'plot-base' });
  const overlay = h('canvas', { class: 'plot-overlay' });
  const wrap = h('div', { class: 'plot-canvas', style: { height: `${o.height || 140}px` } }, base, overlay);
  const legendValues = [];
  const legend = o.legend === false ? null : h('div', { class: 'legend' }, series.map((s, i) => {
    const val = h('span', { class: 'legend-value' });
    legendValues.push(val);
    const item = h('button', {
      type: 'button', class: 'legend-item', 'data-testid': 'legend-item', 'data-label': s.label, title: `show/hide ${s.label}`,
      onclick: (e) => {
        const cur = series[i] || s; // setData swaps the series objects: toggle the current one
        cur.hidden = !cur.hidden;
        item.classList.toggle('off', !!cur.hidden);
        e.currentTarget.blur();
        redraw();
      },
    }, h('span', { class: 'swatch', style: { background: s.color } }), h('span', { class: 'legend-label' }, s.label), val);
    if (s.hidden) item.classList.add('off');
    return item;
  }));
  const el = h('div', { class: 'plot', 'data-testid': o.testid || 'plot', 'data-name': o.title || '' },
    h('div', { class: 'plot-head' }, h('span', { class: 'plot-title' }, o.title || ''), o.note ? h('span', { class: 'plot-note' }, o.note) : null, legend),
    wrap);
  let tr = null;
  let cursor = null;
  let queued = false;

  function redraw() {
    tr = linePlot(base, { series, xRange: o.xRange, yRange: o.yRange, xFmt: o.xFmt, yFmt: o.yFmt, xInt: o.xInt, yInt: o.yInt, empty: o.empty });
    drawCursor(overlay, tr, cursor);
  }
  function setCursor(t) {
    cursor = t;
    el.setAttribute('data-cursor-t', t.toFixed(3));
    drawCursor(overlay, tr, t);
    if (o.valueAt && legendValues.length) {
      series.forEach((s, i) => { legendValues[i].textContent = fmtValue(o.valueAt(s, t)); });
    }
  }
  const ro = new ResizeObserver(() => {
    if (queued) return;
    queued = true;
    requestAnimationFrame(() => { queued = false; if (el.isConnected) redraw(); });
  });
  ro.observe(wrap);

  if (o.onSeek) {
    let dragging = false;
    const seekAt = (e, commit) => {
      if (!tr) return;
      const r = overlay.getBoundingClientRect();
      const xv = clamp(tr.toX(e.clientX - r.left), tr.x0, tr.x1);
      o.onSeek(xv, commit);
    };
    overlay.addEventListener('pointerdown', (e) => {
      if (e.button !== 0) return;
      dragging = true;
      try { overlay.setPointerCapture(e.pointerId); } catch { /* ignore */ }
      seekAt(e, false);
    });
    overlay.addEventListener('pointermove', (e) => { if (dragging) seekAt(e, false); });
    const end = (e) => { if (!dragging) return; dragging = false; seekAt(e, true); };
    overlay.addEventListener('pointerup', end);
    overlay.addEventListener('pointercancel', () => { dragging = false; });
    overlay.classList.add('seekable');
  }
  /** Swap the data (same legend): used by the histogram, which changes with the filter. */
  function setData(list, xRange) {
    const hidden = new Set(series.filter((x) => x.hidden).map((x) => x.label));
    series = prep(list).map((x) => (x.hidden === undefined && hidden.has(x.label) ? { ...x, hidden: true } : x));
    if (xRange) o.xRange = xRange;
    redraw();
  }
  return { el, redraw, setCursor, setData, destroy: () => ro.disconnect() };
}

/* ======================================================================== *
 * Page: episode browser
 * ======================================================================== */

const KNOWN_FLAGS = ['still', 'jerky', 'short', 'low_rate', 'incomplete', 'excluded', 'unreadable'];
const FLAG_MODES = ['any', 'only', 'hide'];

function rowFlags(r) {
  const f = new Set(Array.isArray(r.flags) ? r.flags : []);
  if (r.incomplete) f.add('incomplete');
  if (r.excluded) f.add('excluded');
  if (r.error) f.add('unreadable');
  return f;
}

const rowKey = (r) => `${r.dataset}/${r.id}`;
const episodeHref = (dataset, id, extra = '') => `/episodes/${enc(dataset)}/${enc(id)}${extra}`;

function successText(s) {
  return s === true ? 'yes' : s === false ? 'no' : '—';
}

const COLUMNS = [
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

function compareBy(col, dir) {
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

function histogramOf(rows, serverEdges) {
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

function pageBrowser(root, scope) {
  const q = new URLSearchParams(location.search);
  const st = {
    rows: [],
    stats: null,
    filter: q.get('q') || '',
    sort: COLUMNS.some((c) => c.key === q.get('sort')) ? q.get('sort') : 'date',
    dir: q.get('dir') === 'asc' ? 1 : -1,
    date: q.get('date') || '',
    success: q.get('success') || 'any',
    flags: new Map(),
    selected: new Set(),
    lastClicked: -1,
    visible: [],
  };
  for (const part of (q.get('flags') || '').split(',')) {
    const [f, mode] = part.split(':');
    if (f && FLAG_MODES.includes(mode)) st.flags.set(f, mode);
  }
  const readOnly = !!(state.info && state.info.read_only);

  const filterInput = h('input', {
    type: 'search', class: 'filter', 'data-testid': 'filter', placeholder: 'filter: id, tag, notes, dataset…', value: st.filter, spellcheck: 'false',
    oninput: () => { st.filter = filterInput.value; scheduleUpdate(); },
  });
  const dateSel = h('select', { 'data-testid': 'date-filter', title: 'recording date', onchange: () => { st.date = dateSel.value; update(); } });
  const succSel = h('select', { 'data-testid': 'success-filter', title: 'success', onchange: () => { st.success = succSel.value; update(); } },
    ['any', 'yes', 'no', 'unknown'].map((v) => h('option', { value: v }, v === 'any' ? 'success: any' : `success: ${v}`)));
  succSel.value = st.success;
  const flagBar = h('div', { class: 'flag-filters', 'data-testid': 'flag-filters' });
  const statsEl = h('div', { class: 'stats' });
  const histPlot = makePlot({ series: [{ label: 'episodes', kind: 'bars', x: [0, 1], y: [0], color: '#4ea1ff' }], legend: false, height: 96, testid: 'histogram', yInt: true, xFmt: (v, s) => `${fmtTick(v, s)}s` });
  const selectAll = h('input', { type: 'checkbox', 'data-testid': 'select-all', title: 'select all filtered episodes', onchange: () => toggleAll(selectAll.checked) });
  const selCount = h('span', { class: 'sel-count', 'data-testid': 'selected-count' }, '0 selected');
  const bulkTag = h('input', { type: 'text', class: 'bulk-tag', 'data-testid': 'bulk-tag', placeholder: 'tag', spellcheck: 'false' });
  const bulkSucc = h('select', { 'data-testid': 'bulk-success' },
    h('option', { value: '' }, 'success…'), h('option', { value: 'yes' }, 'yes'), h('option', { value: 'no' }, 'no'), h('option', { value: 'clear' }, 'clear'));
  const bulkMsg = h('span', { class: 'bulk-msg', 'data-testid': 'bulk-result' });
  const bulkButtons = [];
  const bulkBtn = (label, testid, fn) => {
    const b = h('button', { type: 'button', class: 'btn', 'data-testid': testid, onclick: fn }, label);
    bulkButtons.push(b);
    return b;
  };
  const bulkBar = h('div', { class: 'bulk', 'data-testid': 'bulk' },
    h('label', { class: 'select-all' }, selectAll, 'select all filtered'), selCount,
    h('span', { class: 'sep' }),
    bulkTag,
    bulkBtn('+ tag', 'bulk-add-tag', () => { const t = bulkTag.value.trim(); if (t) runBulk({ add_tags: [t] }); }),
    bulkBtn('− tag', 'bulk-remove-tag', () => { const t = bulkTag.value.trim(); if (t) runBulk({ remove_tags: [t] }); }),
    bulkSucc,
    bulkBtn('set', 'bulk-set-success', () => {
      const v = bulkSucc.value;
      if (v) runBulk({ success: v === 'yes' ? true : v === 'no' ? false : null });
    }),
    bulkBtn('exclude', 'bulk-exclude', () => runBulk({ excluded: true })),
    bulkBtn('include', 'bulk-include', () => runBulk({ excluded: false })),
    readOnly ? badge('read-only server: curation edits are refused', 'warn') : null,
    bulkMsg);
  bulkTag.addEventListener('keydown', (e) => { if (e.key === 'Enter') { e.preventDefault(); const t = bulkTag.value.trim(); if (t) runBulk({ add_tags: [t] }); } });
  if (readOnly) { bulkTag.disabled = true; bulkSucc.disabled = true; }

  const thead = h('thead', null, h('tr', null,
    h('th', { class: 'col-check' }),
    COLUMNS.map((c) => h('th', {
      class: `sortable ${c.num ? 'num' : ''}`, 'data-testid': `sort-${c.key}`, 'data-sort': c.key, title: `sort by ${c.label}`,
      onclick: () => {
        if (st.sort === c.key) st.dir = -st.dir; else { st.sort = c.key; st.dir = c.num || c.key === 'date' ? -1 : 1; }
        update();
      },
    }, c.label, h('span', { class: 'sort-ind' })))));
  const tbody = h('tbody');
  const table = h('table', { class: 'grid episodes', 'data-testid': 'episode-table' }, thead, tbody);
  const listStatus = h('div', { class: 'list-status' }, 'Loading episodes…');

  root.append(h('div', { class: 'page browser', 'data-testid': 'browser-page' },
    h('div', { class: 'browser-top' },
      h('div', { class: 'filters panel' }, h('div', { class: 'filter-row' }, filterInput, dateSel, succSel), flagBar),
      h('div', { class: 'stats-panel panel', 'data-testid': 'stats' }, statsEl, histPlot.el)),
    bulkBar, listStatus, h('div', { class: 'table-wrap' }, table)));

  function saveQuery() {
    const p = new URLSearchParams();
    if (st.filter) p.set('q', st.filter);
    if (st.sort !== 'date') p.set('sort', st.sort);
    if (st.dir === 1) p.set('dir', 'asc');
    if (st.date) p.set('date', st.date);
    if (st.success !== 'any') p.set('success', st.success);
    const f = [...st.flags].filter(([, m]) => m !== 'any').map(([k, m]) => `${k}:${m}`).join(',');
    if (f) p.set('flags', f);
    const s = p.toString();
    state.lastBrowserSearch = s ? `?${s}` : '';
    if (scope.alive && location.search !== state.lastBrowserSearch) history.replaceState(null, '', `/${state.lastBrowserSearch}`);
  }

  function filtered() {
    const terms = st.filter.toLowerCase().split(/\s+/).filter(Boolean);
    return st.rows.filter((r) => {
      if (st.date && r.date !== st.date) return false;
      if (st.success === 'yes' && r.success !== true) return false;
      if (st.success === 'no' && r.success !== false) return false;
      if (st.success === 'unknown' && (r.success === true || r.success === false)) return false;
      if (st.flags.size) {
        const f = rowFlags(r);
        for (const [flag, mode] of st.flags) {
          if (mode === 'only' && !f.has(flag)) return false;
          if (mode === 'hide' && f.has(flag)) return false;
        }
      }
      if (terms.length) {
        const hay = [r.id, r.dataset, r.notes || '', ...(r.tags || [])].join(' ').toLowerCase();
        for (const t of terms) if (!hay.includes(t)) return false;
      }
      return true;
    });
  }

  function renderFlagBar() {
    const all = new Set(KNOWN_FLAGS);
    for (const r of st.rows) for (const f of rowFlags(r)) all.add(f);
    fill(flagBar, h('span', { class: 'muted' }, 'flags:'), [...all].map((f) => {
      const mode = st.flags.get(f) || 'any';
      const n = st.rows.filter((r) => rowFlags(r).has(f)).length;
      return h('button', {
        type: 'button', class: `flag-toggle mode-${mode}`, 'data-testid': `flag-filter-${f}`, 'data-flag': f, 'data-mode': mode,
        title: 'click: any → only these → hide these',
        onclick: () => {
          const next = FLAG_MODES[(FLAG_MODES.indexOf(mode) + 1) % FLAG_MODES.length];
          if (next === 'any') st.flags.delete(f); else st.flags.set(f, next);
          renderFlagBar();
          update();
        },
      }, mode === 'only' ? '✓ ' : mode === 'hide' ? '✕ ' : '', f, h('span', { class: 'count' }, String(n)));
    }));
  }

  function renderDates() {
    const dates = [...new Set(st.rows.map((r) => r.date).filter(Boolean))].sort().reverse();
    if (st.date && !dates.includes(st.date)) dates.unshift(st.date);
    fill(dateSel, h('option', { value: '' }, 'all dates'), dates.map((d) => h('option', { value: d }, d)));
    dateSel.value = st.date;
  }

  function selectedVisible() {
    return st.visible.filter((r) => st.selected.has(rowKey(r)));
  }

  function renderSelection() {
    const n = selectedVisible().length;
    selCount.textContent = `${n} selected${st.selected.size > n ? ` (${st.selected.size - n} hidden by the filter)` : ''}`;
    selectAll.checked = n > 0 && n === st.visible.length;
    selectAll.indeterminate = n > 0 && n < st.visible.length;
    for (const b of bulkButtons) b.disabled = readOnly || n === 0;
  }

  function toggleAll(on) {
    for (const r of st.visible) { if (on) st.selected.add(rowKey(r)); else st.selected.delete(rowKey(r)); }
    for (const cb of tbody.querySelectorAll('input[type=checkbox]')) cb.checked = on;
    renderSelection();
  }

  function renderStats(rows) {
    const hours = rows.reduce((a, r) => a + (isNum(r.duration_s) ? r.duration_s : 0), 0) / 3600;
    const frames = rows.reduce((a, r) => a + (isNum(r.frames) ? r.frames : 0), 0);
    const bytes = rows.reduce((a, r) => a + (isNum(r.bytes) ? r.bytes : 0), 0);
    fill(statsEl, 
      h('div', { class: 'stat' }, h('span', { class: 'stat-v', 'data-testid': 'stat-count' }, String(rows.length)), h('span', { class: 'stat-k' }, `episodes${rows.length !== st.rows.length ? ` of ${st.rows.length}` : ''}`)),
      h('div', { class: 'stat' }, h('span', { class: 'stat-v', 'data-testid': 'stat-hours' }, hours.toFixed(hours < 10 ? 3 : 1)), h('span', { class: 'stat-k' }, 'hours')),
      h('div', { class: 'stat' }, h('span', { class: 'stat-v' }, fmtInt(frames)), h('span', { class: 'stat-k' }, 'frames')),
      h('div', { class: 'stat' }, h('span', { class: 'stat-v' }, fmtBytes(bytes)), h('span', { class: 'stat-k' }, 'on disk')),
    );
    const hist = histogramOf(rows, st.stats && st.stats.histogram && st.stats.histogram.edges_s);
    histPlot.el.setAttribute('data-counts', hist.counts.join(','));
    histPlot.setData([{ label: 'episodes', kind: 'bars', x: hist.edges, y: hist.counts, color: '#4ea1ff' }], [hist.edges[0], hist.edges[hist.edges.length - 1]]);
  }
  scope.defer(() => histPlot.destroy());

  function renderRows() {
    const col = COLUMNS.find((c) => c.key === st.sort) || COLUMNS[0];
    const rows = filtered().sort(compareBy(col, st.dir));
    st.visible = rows;
    for (const th of thead.querySelectorAll('th[data-sort]')) {
      const on = th.dataset.sort === st.sort;
      th.classList.toggle('sorted', on);
      th.setAttribute('aria-sort', on ? (st.dir === 1 ? 'ascending' : 'descending') : 'none');
      th.querySelector('.sort-ind').textContent = on ? (st.dir === 1 ? ' ▲' : ' ▼') : '';
    }
    const frag = document.createDocumentFragment();
    rows.forEach((r, idx) => {
      const key = rowKey(r);
      const cb = h('input', {
        type: 'checkbox', 'data-testid': 'row-select', checked: st.selected.has(key), title: 'select (shift: range)',
        onclick: (e) => {
          e.stopPropagation();
          const on = cb.checked;
          if (e.shiftKey && st.lastClicked >= 0) {
            const [a, b] = [Math.min(st.lastClicked, idx), Math.max(st.lastClicked, idx)];
            for (let i = a; i <= b; i++) { const k = rowKey(st.visible[i]); if (on) st.selected.add(k); else st.selected.delete(k); }
            tbody.querySelectorAll('input[type=checkbox]').forEach((el, i) => { if (i >= a && i <= b) el.checked = on; });
          } else if (on) st.selected.add(key); else st.selected.delete(key);
          st.lastClicked = idx;
          renderSelection();
        },
      });
      const tr = h('tr', {
        class: `episode-row${r.excluded ? ' excluded' : ''}${r.error ? ' broken' : ''}`,
        'data-testid': 'episode-row', 'data-episode-id': r.id, 'data-dataset': r.dataset, title: r.error ? `cannot be read: ${r.error}` : '',
        onclick: (e) => {
          if (e.target.closest('input, a, button, label')) return;
          if (window.getSelection && String(window.getSelection()).length) return;
          navigate(episodeHref(r.dataset, r.id));
        },
      }, h('td', { class: 'col-check' }, cb), COLUMNS.map((c) => h('td', { class: `col-${c.key}${c.num ? ' num' : ''}` }, c.cell ? c.cell(r) : String(c.get(r) ?? '—'))));
      frag.append(tr);
    });
    fill(tbody, frag);
    if (!st.rows.length) listStatus.textContent = 'No episodes in this dataset yet.';
    else if (!rows.length) listStatus.textContent = 'No episode matches the filter.';
    else listStatus.textContent = '';
    return rows;
  }

  // typing re-renders once per animation frame, not once per key (large datasets)
  let updateQueued = false;
  function scheduleUpdate() {
    if (updateQueued) return;
    updateQueued = true;
    requestAnimationFrame(() => { updateQueued = false; if (scope.alive) update(); });
  }

  function update() {
    const rows = renderRows();
    renderStats(rows);
    renderSelection();
    saveQuery();
  }

  async function load() {
    try {
      const d = await scope.api('/api/episodes');
      if (!scope.alive) return;
      st.rows = Array.isArray(d && d.episodes) ? d.episodes : [];
      st.stats = d && d.stats;
      const keys = new Set(st.rows.map(rowKey));
      for (const k of [...st.selected]) if (!keys.has(k)) st.selected.delete(k);
      renderDates();
      renderFlagBar();
      update();
    } catch (e) {
      if (isAbort(e) || !scope.alive || e.status === 401) return;
      fill(listStatus, errorCard('Could not load the episode list', e, h('button', { class: 'btn', onclick: () => { listStatus.textContent = 'Loading episodes…'; load(); } }, 'Retry')));
    }
  }

  async function runBulk(change) {
    const eps = selectedVisible().map((r) => ({ dataset: r.dataset, id: r.id }));
    if (!eps.length || readOnly) return;
    const body = { episodes: eps, add_tags: change.add_tags || [], remove_tags: change.remove_tags || [] };
    if ('success' in change) body.success = change.success;
    if ('excluded' in change) body.excluded = change.excluded;
    for (const b of bulkButtons) b.disabled = true;
    bulkMsg.className = 'bulk-msg';
    bulkMsg.textContent = `updating ${eps.length}…`;
    try {
      const res = await scope.api('/api/curation/bulk', { method: 'POST', body });
      if (!scope.alive) return;
      const errs = (res && res.errors) || [];
      bulkMsg.textContent = `updated ${res && isNum(res.updated) ? res.updated : '?'}${errs.length ? `, ${errs.length} failed: ${errs.slice(0, 3).map((x) => `${x.id}: ${x.error}`).join('; ')}` : ''}`;
      bulkMsg.classList.toggle('bad', errs.length > 0);
      bulkMsg.classList.toggle('good', errs.length === 0);
      await load();
    } catch (e) {
      if (isAbort(e) || !scope.alive) return;
      bulkMsg.textContent = `failed: ${e.message}`;
      bulkMsg.classList.add('bad');
      renderSelection();
    }
  }

  renderFlagBar();
  load();
}

/* ======================================================================== *
 * Page: episode view
 * ======================================================================== */

const SPEEDS = [0.25, 0.5, 1, 2, 4];
const EVENT_COLORS = {
  engaged: '#4fd18b', released: '#7d8699', record_start: '#ff5f5f', record_stop: '#ff9f5f', clamped: '#f5c542',
  frozen: '#c77dff', drop: '#ff5fa2', calibrated: '#4ea1ff', discard_last: '#ff3b3b',
};

function pageEpisode(root, scope, dataset, id) {
  const base = `/api/episodes/${enc(dataset)}/${enc(id)}`;
  const back = h('a', { href: `/${state.lastBrowserSearch}`, class: 'back' }, '← Episodes');
  root.append(h('div', { class: 'loading' }, `Loading ${dataset}/${id}…`));
  scope.api(base).then((ep) => {
    if (!scope.alive) return;
    fill(root);
    buildEpisode(root, scope, ep || {}, base, back, dataset, id);
  }).catch((e) => {
    if (isAbort(e) || !scope.alive || e.status === 401) return;
    const title = e.kind === 'broken' || e.status === 422 ? `Episode ${dataset}/${id} cannot be read`
      : e.status === 404 ? `Episode ${dataset}/${id} not found` : `Episode ${dataset}/${id}`;
    fill(root, h('div', { class: 'page' }, back, errorCard(title, e)));
  });
}

function buildEpisode(root, scope, ep, base, back, dataset, id) {
  const params = new URLSearchParams(location.search);
  const views = Array.isArray(ep.views) && ep.views.length ? ep.views : ['raw'];
  let view = views.includes(params.get('view')) ? params.get('view') : views[0];
  const duration = Math.max(0, Number(ep.duration_s) || 0);
  const rateOf = (v) => Number(ep.rates_hz && ep.rates_hz[v]) || (v === 'raw' ? Number(ep.target_hz) : parseFloat(v)) || 30;
  const startT = parseFloat(params.get('t'));
  const clock = { t: clamp(Number.isFinite(startT) ? startT : 0, 0, duration), playing: false, speed: 1, rate: rateOf(view) };
  let plots = [];
  let cams = [];
  let scrubbing = false;
  let raf = 0;
  let lastTs = 0;
  let urlTimer = 0;

  /* ---- layout ---- */
  const flagsEl = h('span', { class: 'ep-flags' });
  const playBtn = h('button', { type: 'button', class: 'btn play', 'data-testid': 'play', title: 'play / pause (space)', onclick: (e) => { e.currentTarget.blur(); toggle(); } }, '▶');
  const stepBack = h('button', { type: 'button', class: 'btn', 'data-testid': 'step-back', title: 'previous frame (←; shift: −1 s)', onclick: (e) => { e.currentTarget.blur(); step(-1 / clock.rate); } }, '−1f');
  const stepFwd = h('button', { type: 'button', class: 'btn', 'data-testid': 'step-forward', title: 'next frame (→; shift: +1 s)', onclick: (e) => { e.currentTarget.blur(); step(1 / clock.rate); } }, '+1f');
  const speedSel = h('select', { 'data-testid': 'speed', title: 'speed ([ and ])', onchange: () => { clock.speed = parseFloat(speedSel.value) || 1; } },
    SPEEDS.map((s) => h('option', { value: String(s) }, `${s}×`)));
  speedSel.value = '1';
  const scrubber = h('input', { type: 'range', class: 'scrubber', 'data-testid': 'scrubber', min: '0', max: String(duration), step: 'any', value: String(clock.t), title: 'seek' });
  const timeLabel = h('span', { class: 'time', 'data-testid': 'time' });
  const frameLabel = h('span', { class: 'frame-no muted' });
  const viewToggle = h('div', { class: 'seg', 'data-testid': 'view-toggle' }, views.map((v) => h('button', {
    type: 'button', class: 'seg-btn', 'data-view': v, 'data-testid': `view-${v}`, title: `${v} (${rateOf(v)} Hz)`,
    onclick: (e) => { e.currentTarget.blur(); setView(v); },
  }, v === 'raw' ? `raw ${rateOf(v)} Hz` : v)));
  const camsEl = h('div', { class: 'cams', 'data-testid': 'cameras' });
  const player = h('section', { class: 'player panel', 'data-testid': 'player', 'data-playing': 'false', 'data-duration': duration.toFixed(3) },
    camsEl,
    h('div', { class: 'controls' }, stepBack, playBtn, stepFwd, speedSel, scrubber, timeLabel, frameLabel, views.length > 1 ? viewToggle : h('span', { class: 'muted' }, view)));
  const plotsEl = h('div', { class: 'plots', 'data-testid': 'plots' });
  const seriesNote = h('div', { class: 'series-note muted' });
  const laneCursor = h('div', { class: 'lane-cursor' });
  const lane = h('div', { class: 'events-lane', 'data-testid': 'events-lane', style: { marginLeft: `${PAD.l}px`, marginRight: `${PAD.r}px` } }, laneCursor);
  const evList = h('div', { class: 'event-list' });
  const curation = buildCuration(scope, ep, base, (summary) => renderHead(summary));

  root.append(h('div', { class: 'page episode', 'data-testid': 'episode-page', 'data-episode-id': ep.id || id, 'data-dataset': ep.dataset || dataset },
    h('div', { class: 'ep-head' }, back, h('h1', { class: 'ep-title', 'data-testid': 'episode-title' }, ep.id || id), h('span', { class: 'muted' }, ep.dataset || dataset), flagsEl),
    h('div', { class: 'ep-body' },
      h('div', { class: 'ep-main' }, player,
        section('Time series', { class: 'panel plots-panel' }, seriesNote, plotsEl,
          h('div', { class: 'lane-row' }, h('span', { class: 'lane-label' }, 'events'), lane))),
      h('div', { class: 'ep-side' }, curation.el, infoPanel(ep), section(`Events (${(ep.events || []).length})`, { 'data-testid': 'event-list' }, evList)))));

  /* ---- header badges ---- */
  function renderHead(s) {
    const f = [...rowFlags(s)];
    fill(flagsEl, 
      f.map((x) => badge(x, `flag flag-${x}`, { 'data-testid': 'flag' })),
      s.error ? badge('unreadable', 'bad', { title: s.error }) : null);
  }
  renderHead(ep);

  /* ---- clock ---- */
  function renderTime() {
    const t = clock.t;
    const ts = t.toFixed(3);
    player.setAttribute('data-t', ts);
    if (!scrubbing) scrubber.value = String(t);
    timeLabel.textContent = `${ts} / ${duration.toFixed(3)} s`;
    frameLabel.textContent = `#${Math.round(t * clock.rate)}`;
    plotsEl.setAttribute('data-cursor-t', ts);
    for (const p of plots) p.setCursor(t);
    laneCursor.style.left = `${duration > 0 ? (t / duration) * 100 : 0}%`;
    for (const c of cams) pumpCamera(c);
    maybeDetail();
  }

  function setTime(t, commit = false) {
    clock.t = clamp(Number.isFinite(t) ? t : 0, 0, duration);
    renderTime();
    if (commit) scheduleUrl();
  }

  function scheduleUrl() {
    if (urlTimer) scope.cancel(urlTimer);
    urlTimer = scope.later(() => {
      urlTimer = 0;
      const p = new URLSearchParams(location.search);
      p.set('t', clock.t.toFixed(3));
      if (views.length > 1 || view !== 'raw') p.set('view', view); else p.delete('view');
      history.replaceState(history.state, '', `${location.pathname}?${p}`);
    }, 120);
  }

  function tick(ts) {
    raf = 0;
    if (!scope.alive || !clock.playing) return;
    const dt = lastTs ? Math.min(0.25, (ts - lastTs) / 1000) : 0;
    lastTs = ts;
    const t = clock.t + dt * clock.speed;
    if (t >= duration) { setTime(duration); pause(); return; }
    setTime(t);
    raf = requestAnimationFrame(tick);
  }

  function play() {
    if (clock.playing || duration <= 0) return;
    if (clock.t >= duration - 1e-6) setTime(0);
    clock.playing = true;
    lastTs = 0;
    raf = requestAnimationFrame(tick);
    renderPlayState();
  }

  function pause() {
    if (raf) cancelAnimationFrame(raf);
    raf = 0;
    if (!clock.playing) return;
    clock.playing = false;
    renderPlayState();
    scheduleUrl();
  }

  function toggle() { if (clock.playing) pause(); else play(); }

  function renderPlayState() {
    playBtn.textContent = clock.playing ? '▮▮' : '▶';
    playBtn.classList.toggle('active', clock.playing);
    player.setAttribute('data-playing', String(clock.playing));
  }

  function step(dt) {
    pause();
    setTime(clock.t + dt, true);
  }

  function setSpeed(delta) {
    const i = clamp(SPEEDS.indexOf(clock.speed) + delta, 0, SPEEDS.length - 1);
    clock.speed = SPEEDS[i];
    speedSel.value = String(clock.speed);
  }

  scrubber.addEventListener('pointerdown', () => { scrubbing = true; });
  scrubber.addEventListener('input', () => setTime(parseFloat(scrubber.value)));
  scrubber.addEventListener('change', () => { scrubbing = false; setTime(parseFloat(scrubber.value), true); });
  scope.on(window, 'pointerup', () => { scrubbing = false; });

  scope.on(document, 'keydown', (e) => {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    const tg = e.target;
    const tag = tg && tg.tagName;
    if (tag === 'TEXTAREA' || tag === 'SELECT' || (tg && tg.isContentEditable)) return;
    if (tag === 'INPUT' && !['range', 'checkbox', 'radio', 'button'].includes(tg.type)) return;
    if (e.key === ' ' && (tag === 'BUTTON' || tag === 'INPUT')) return; // let a focused control act
    const fs = e.shiftKey ? 1 : 1 / clock.rate;
    switch (e.key) {
      case ' ': toggle(); break;
      case 'ArrowRight': step(fs); break;
      case 'ArrowLeft': step(-fs); break;
      case ']': setSpeed(1); break;
      case '[': setSpeed(-1); break;
      case 'Home': pause(); setTime(0, true); break;
      case 'End': pause(); setTime(duration, true); break;
      default: return;
    }
    e.preventDefault();
  });
  scope.defer(() => { if (raf) cancelAnimationFrame(raf); for (const c of cams) dropCamera(c); for (const p of plots) p.destroy(); });

  /* ---- cameras: one request in flight each ---- */
  function buildCameras() {
    for (const c of cams) dropCamera(c);
    const streams = (ep.cameras && ep.cameras[view]) || [];
    cams = streams.map(makeCamera);
    fill(camsEl, ...cams.map((c) => c.tile));
    if (!cams.length) camsEl.append(h('div', { class: 'muted pad' }, `No camera streams in the ${view} view.`));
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
    const url = `${base}/frame?view=${enc(view)}&stream=${enc(c.stream)}&t_s=${t.toFixed(6)}`;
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

  /* ---- plots ---- */
  // A long episode first answers `complete: false` (a sample) while the server reads the whole
  // file in the background: re-ask the same URL with back-off until it is complete, and meanwhile
  // fetch a full-resolution window around the cursor and draw it over the sample.
  const DETAIL_HALF_S = 15;
  const POLL_MAX_MS = 8000;
  const POLL_FOR_MS = 120_000;
  let seriesReq = 0;
  let seriesData = null; // the last whole-range answer
  let detail = null; // { from, to, center, groups } full-resolution window around the cursor
  let detailBusy = false;
  let pollTimer = 0;
  let plotGroups = ''; // the group/label layout the current plots were built for

  function loadSeries() {
    const my = ++seriesReq;
    if (pollTimer) scope.cancel(pollTimer);
    pollTimer = 0;
    seriesData = null;
    detail = null;
    detailBusy = false;
    for (const p of plots) p.destroy();
    plots = [];
    plotGroups = '';
    fill(plotsEl, h('div', { class: 'muted pad' }, 'Loading time series…'));
    seriesNote.textContent = '';
    const url = `${base}/series?view=${enc(view)}&from_s=0&to_s=${duration.toFixed(3)}&max_points=2000`;
    const started = Date.now();
    let delay = 1000;
    const again = () => {
      if (Date.now() - started + delay > POLL_FOR_MS) {
        seriesNote.textContent = 'sampled: long episode, the full data was not ready in time (reload to try again)';
        return;
      }
      pollTimer = scope.later(() => { pollTimer = 0; ask(); }, delay);
      delay = Math.min(POLL_MAX_MS, delay * 2);
    };
    const ask = () => {
      scope.api(url).then((s) => {
        if (my !== seriesReq || !scope.alive) return;
        seriesData = s || {};
        if (seriesData.complete === false) {
          seriesNote.textContent = 'sampled: long episode, points are thinned (max 2000 per line) — loading the full data…';
          drawSeries();
          maybeDetail();
          again();
        } else {
          detail = null;
          seriesNote.textContent = '';
          drawSeries();
        }
      }).catch((e) => {
        if (isAbort(e) || my !== seriesReq || !scope.alive || e.status === 401) return;
        if (seriesData) { again(); return; } // keep the sample on screen, try again later
        fill(plotsEl, errorCard(`Time series (${view}) failed`, e));
      });
    };
    ask();
  }

  /** While the series is sampled: keep a full-resolution window around the cursor (one request at a time). */
  function maybeDetail() {
    if (!seriesData || seriesData.complete !== false || detailBusy || !scope.alive) return;
    const t = clock.t;
    if (detail && Math.abs(t - detail.center) <= DETAIL_HALF_S / 2) return; // still in the middle half
    const my = seriesReq;
    const from = Math.max(0, t - DETAIL_HALF_S);
    const to = Math.min(duration, t + DETAIL_HALF_S);
    detailBusy = true;
    const url = `${base}/series?view=${enc(view)}&from_s=${from.toFixed(3)}&to_s=${to.toFixed(3)}&max_points=2000`;
    scope.api(url).then((d) => {
      if (my !== seriesReq || !scope.alive) return;
      detailBusy = false;
      if (!seriesData || seriesData.complete !== false) return; // the whole series arrived meanwhile
      const f = isNum(d && d.from_s) ? d.from_s : from;
      const tt = isNum(d && d.to_s) ? d.to_s : to;
      detail = { from: f, to: tt, center: t, groups: Array.isArray(d && d.groups) ? d.groups : [] };
      drawSeries();
      maybeDetail(); // the cursor may have moved on while this was in flight
    }).catch((e) => {
      if (my !== seriesReq) return;
      detailBusy = false;
      if (isAbort(e) || !scope.alive) return;
      detail = { from, to, center: t, groups: [] }; // do not retry before the cursor moves on
    });
  }

  /** The sampled group with the detail window's points in place of the sampled ones there (by time). */
  function mergeGroup(g, d, from, to) {
    const ts = Array.isArray(g.t_s) ? g.t_s : [];
    const dts = Array.isArray(d.t_s) ? d.t_s : [];
    const labels = Array.isArray(g.labels) ? g.labels : [];
    const dl = Array.isArray(d.labels) ? d.labels : [];
    const cols = labels.map((l, i) => ({ src: (g.values && g.values[i]) || [], det: (d.values && d.values[dl.indexOf(l)]) || null, out: [] }));
    const t = [];
    const pushS = (i) => { t.push(ts[i]); for (const c of cols) c.out.push(c.src[i] ?? null); };
    let i = 0;
    while (i < ts.length && ts[i] < from) pushS(i++);
    for (let j = 0; j < dts.length; j++) {
      if (!(dts[j] >= from && dts[j] <= to)) continue;
      t.push(dts[j]);
      for (const c of cols) c.out.push(c.det ? c.det[j] ?? null : null);
    }
    while (i < ts.length && ts[i] <= to) i++;
    while (i < ts.length) pushS(i++);
    return { ...g, t_s: t, values: cols.map((c) => c.out) };
  }

  function currentGroups() {
    const groups = Array.isArray(seriesData && seriesData.groups) ? seriesData.groups : [];
    if (!detail || !detail.groups.length || seriesData.complete !== false) return groups;
    return groups.map((g) => {
      const d = detail.groups.find((x) => x.name === g.name);
      return d ? mergeGroup(g, d, detail.from, detail.to) : g;
    });
  }

  /** Draw the series; new data for the same groups updates the plots in place (legend, cursor kept). */
  function drawSeries() {
    const groups = currentGroups();
    const layout = JSON.stringify(groups.map((g) => [g.name, g.labels]));
    const toSeries = (g) => {
      const ts = Array.isArray(g.t_s) ? g.t_s : [];
      const labels = Array.isArray(g.labels) ? g.labels : [];
      return labels.map((label, i) => ({ label, x: ts, y: (g.values && g.values[i]) || [] }));
    };
    if (layout === plotGroups && plots.length === groups.length && groups.length) {
      groups.forEach((g, i) => { plots[i].setData(toSeries(g)); plots[i].setCursor(clock.t); });
      return;
    }
    for (const p of plots) p.destroy();
    plots = [];
    plotGroups = layout;
    fill(plotsEl);
    if (!groups.length) { plotsEl.append(h('div', { class: 'muted pad' }, 'No time series in this view.')); return; }
    for (const g of groups) {
      const p = makePlot({
        title: g.name,
        testid: 'plot',
        series: toSeries(g),
        xRange: [0, duration || 1],
        xFmt: (v, st) => `${fmtTick(v, st)}s`,
        height: 130,
        onSeek: (t, commit) => { pause(); setTime(t, commit); },
        valueAt: (ser, t) => { const i = indexAt(ser.x, t); return i >= 0 ? ser.y[i] : null; },
      });
      p.el.setAttribute('data-group', g.name);
      plots.push(p);
      plotsEl.append(p.el);
      p.setCursor(clock.t);
    }
  }

  /* ---- events ---- */
  /** Long episodes: the first answer samples the teleop events; ask again (backoff) until a
   * background scan has them all. */
  function loadEvents() {
    if (ep.events_complete !== false) return;
    const started = Date.now();
    let delay = 1000;
    const ask = () => {
      scope.api(`${base}/events`).then((r) => {
        if (!scope.alive || !r) return;
        ep.events = Array.isArray(r.events) ? r.events : ep.events;
        ep.events_complete = r.complete;
        renderEvents();
        if (r.complete === false && Date.now() - started + delay < POLL_FOR_MS) {
          scope.later(ask, delay);
          delay = Math.min(POLL_MAX_MS, delay * 2);
        }
      }).catch((e) => {
        if (isAbort(e) || !scope.alive || e.status === 401) return;
        if (Date.now() - started + delay < POLL_FOR_MS) scope.later(ask, delay);
      });
    };
    scope.later(ask, delay);
  }

  function renderEvents() {
    const evs = Array.isArray(ep.events) ? ep.events : [];
    const markers = evs.map((ev) => {
      const t = Number(ev.t_s) || 0;
      const detail = ev.detail && typeof ev.detail === 'object' ? Object.entries(ev.detail).map(([k, v]) => `${k}: ${fmtValue(v)}`).join('\n') : '';
      return h('button', {
        type: 'button', class: `ev ev-${ev.kind}`, 'data-testid': 'event', 'data-kind': ev.kind, 'data-t': t.toFixed(3),
        style: { left: `${duration > 0 ? clamp(t / duration, 0, 1) * 100 : 0}%`, background: EVENT_COLORS[ev.kind] || '#aab' },
        title: `${t.toFixed(3)} s · ${ev.kind}${ev.label ? ` — ${ev.label}` : ''}${detail ? `\n${detail}` : ''}`,
        onclick: (e) => { e.currentTarget.blur(); pause(); setTime(t, true); },
      });
    });
    fill(lane, laneCursor, ...markers);
    const title = evList.parentElement && evList.parentElement.querySelector('.panel-title');
    if (title) title.textContent = `Events (${evs.length}${ep.events_complete === false ? ', sampled' : ''})`;
    fill(evList, evs.length ? h('table', { class: 'grid compact' }, h('tbody', null, evs.map((ev) => {
      const t = Number(ev.t_s) || 0;
      return h('tr', { class: 'clickable', onclick: () => { pause(); setTime(t, true); } },
        h('td', { class: 'num' }, t.toFixed(2)),
        h('td', null, h('span', { class: 'dot', style: { background: EVENT_COLORS[ev.kind] || '#aab' } }), ev.kind),
        h('td', { class: 'muted' }, ev.label || ''));
    }))) : h('div', { class: 'muted' }, 'none'));
  }

  function setView(v) {
    if (v === view || !views.includes(v)) return;
    view = v;
    clock.rate = rateOf(v);
    player.setAttribute('data-rate', String(clock.rate));
    player.setAttribute('data-view', v);
    for (const b of viewToggle.querySelectorAll('[data-view]')) b.classList.toggle('active', b.dataset.view === v);
    buildCameras();
    loadSeries();
    renderTime();
    scheduleUrl();
  }

  player.setAttribute('data-rate', String(clock.rate));
  player.setAttribute('data-view', view);
  for (const b of viewToggle.querySelectorAll('[data-view]')) b.classList.toggle('active', b.dataset.view === view);
  buildCameras();
  renderEvents();
  loadEvents();
  loadSeries();
  renderTime();
}

function infoPanel(ep) {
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
    ep.salvage ? h('details', null, h('summary', null, 'Salvage'), h('pre', { class: 'json' }, JSON.stringify(ep.salvage, null, 1))) : null);
}

/** Curation panel: tag chips, success, notes, excluded; PATCHes serialised one after another. */
function buildCuration(scope, ep, base, onSummary) {
  const readOnly = !!(state.info && state.info.read_only);
  const local = { tags: [...(ep.tags || [])], success: ep.success === true || ep.success === false ? ep.success : null, notes: ep.notes || '', excluded: !!ep.excluded };
  let queue = Promise.resolve();
  let pending = 0;
  // tag edits not answered yet: sent as add_tags/remove_tags (never the whole list, so two tabs
  // do not overwrite each other); shown on top of the server's latest tags until answered
  const tagOps = [];
  const withTagOps = (tags) => {
    const out = [...tags];
    for (const op of tagOps) {
      const i = out.indexOf(op.tag);
      if (op.add && i < 0) out.push(op.tag);
      else if (!op.add && i >= 0) out.splice(i, 1);
    }
    return out;
  };

  const chips = h('div', { class: 'chips', 'data-testid': 'tags' });
  const tagInput = h('input', { type: 'text', class: 'tag-input', 'data-testid': 'tag-input', placeholder: 'add tag, Enter', disabled: readOnly, spellcheck: 'false' });
  const successSel = h('select', { 'data-testid': 'success-select', disabled: readOnly },
    h('option', { value: 'unknown' }, 'unknown'), h('option', { value: 'yes' }, 'yes'), h('option', { value: 'no' }, 'no'));
  const notes = h('textarea', { class: 'notes', 'data-testid': 'notes', rows: '3', placeholder: 'notes', disabled: readOnly });
  const notesSave = h('button', { type: 'button', class: 'btn', 'data-testid': 'notes-save', disabled: readOnly }, 'Save notes');
  const excluded = h('input', { type: 'checkbox', 'data-testid': 'excluded', disabled: readOnly });
  const saving = h('span', { class: 'saving', 'data-testid': 'saving', hidden: true }, 'saving…');
  const saved = h('span', { class: 'saved', 'data-testid': 'saved', hidden: true }, 'saved');
  const err = h('div', { class: 'save-error', 'data-testid': 'save-error', hidden: true });

  function renderChips() {
    fill(chips, ...local.tags.map((t) => h('span', { class: 'chip', 'data-testid': 'tag', 'data-tag': t },
      h('span', { class: 'chip-text' }, t),
      readOnly ? null : h('button', { type: 'button', class: 'chip-x', 'data-testid': 'tag-remove', title: `remove ${t}`, onclick: () => removeTag(t) }, '×'))));
    if (!local.tags.length) chips.append(h('span', { class: 'muted' }, 'no tags'));
  }
  function renderFields() {
    successSel.value = local.success === true ? 'yes' : local.success === false ? 'no' : 'unknown';
    excluded.checked = local.excluded;
  }

  function patch(body, op = null) {
    pending++;
    saved.hidden = true;
    saving.hidden = false;
    err.hidden = true;
    queue = queue.then(async () => {
      try {
        let s;
        try {
          s = await scope.api(`${base}/curation`, { method: 'PATCH', body });
        } finally {
          if (op && tagOps.includes(op)) tagOps.splice(tagOps.indexOf(op), 1);
        }
        if (!scope.alive) return;
        if (s && typeof s === 'object') {
          // the reply is the updated summary: its tags are the truth (plus edits still queued)
          if (Array.isArray(s.tags)) { local.tags = withTagOps(s.tags); renderChips(); }
          if ('success' in s && pending === 1) local.success = s.success === true || s.success === false ? s.success : null;
          if ('excluded' in s && pending === 1) local.excluded = !!s.excluded;
          if (typeof s.notes === 'string' && 'notes' in body) { local.notes = s.notes; }
          onSummary({ ...ep, ...s });
        }
        pending--;
        if (pending === 0) {
          saving.hidden = true;
          saved.hidden = false;
          saved.textContent = `saved ${new Date().toLocaleTimeString()}`;
          renderChips();
          renderFields();
        }
      } catch (e) {
        pending--;
        if (isAbort(e) || !scope.alive) return;
        saving.hidden = pending === 0;
        err.hidden = false;
        fill(err, errorCard('Not saved', e));
        // show what the server has, not what we hoped for
        scope.api(base).then((fresh) => {
          if (!fresh || !scope.alive) return;
          local.tags = withTagOps(fresh.tags || []);
          local.success = fresh.success === true || fresh.success === false ? fresh.success : null;
          local.excluded = !!fresh.excluded;
          renderChips();
          renderFields();
        }).catch(() => { /* the error card already says it */ });
      }
    });
  }

  function addTag(tag) {
    if (local.tags.includes(tag)) return;
    const op = { add: true, tag };
    tagOps.push(op);
    local.tags = [...local.tags, tag];
    renderChips();
    patch({ add_tags: [tag] }, op);
  }

  function removeTag(tag) {
    const op = { add: false, tag };
    tagOps.push(op);
    local.tags = local.tags.filter((x) => x !== tag);
    renderChips();
    patch({ remove_tags: [tag] }, op);
  }

  tagInput.addEventListener('keydown', (e) => {
    if (e.key !== 'Enter') return;
    e.preventDefault();
    const add = tagInput.value.split(',').map((t) => t.trim()).filter(Boolean);
    tagInput.value = '';
    for (const t of new Set(add)) addTag(t);
  });
  successSel.addEventListener('change', () => {
    const v = successSel.value;
    local.success = v === 'yes' ? true : v === 'no' ? false : null;
    patch({ success: local.success });
  });
  excluded.addEventListener('change', () => {
    local.excluded = excluded.checked;
    patch({ excluded: local.excluded });
  });
  const saveNotes = () => {
    local.notes = notes.value;
    notesSave.classList.remove('dirty');
    patch({ notes: local.notes });
  };
  notesSave.addEventListener('click', saveNotes);
  notes.addEventListener('input', () => notesSave.classList.toggle('dirty', notes.value !== local.notes));
  notes.addEventListener('keydown', (e) => { if (e.key === 'Enter' && (e.ctrlKey || e.metaKey)) { e.preventDefault(); saveNotes(); } });
  notes.value = local.notes;
  renderChips();
  renderFields();

  const el = section('Curation', { class: 'panel curation', 'data-testid': 'curation' },
    readOnly ? h('div', { class: 'warn-text small', 'data-testid': 'read-only' }, 'Read-only server: curation edits are refused.') : null,
    h('div', { class: 'field' }, h('label', null, 'tags'), chips, tagInput),
    h('div', { class: 'field row' }, h('label', null, 'success'), successSel,
      h('label', { class: 'check' }, excluded, 'excluded')),
    h('div', { class: 'field' }, h('label', null, 'notes'), notes, h('div', { class: 'row' }, notesSave, h('span', { class: 'muted small' }, 'Ctrl+Enter'))),
    h('div', { class: 'save-state' }, saving, saved), err);
  return { el };
}

/* ======================================================================== *
 * Page: live
 * ======================================================================== */

function policiesTable(policies) {
  const list = Array.isArray(policies) ? policies : [];
  if (!list.length) return h('div', { class: 'muted', 'data-testid': 'no-policies' }, 'No policy server seen on the bus.');
  return h('table', { class: 'grid', 'data-testid': 'policies-table' },
    h('thead', null, h('tr', null, ['name', 'checkpoint', 'model', 'device', 'sessions', 'closed loop', 'requests', 'errors', 'swaps', 'p50 ms', 'p99 ms', 'mean batch', 'age']
      .map((c, i) => h('th', { class: i >= 4 && i !== 5 ? 'num' : '' }, c)))),
    h('tbody', null, list.map((p) => {
      const s = p.status || {};
      const loops = Array.isArray(s.closed_loop_robots) ? s.closed_loop_robots.join(', ') : fmtValue(s.closed_loop_robots);
      return h('tr', { 'data-testid': 'policy', 'data-name': p.name },
        h('td', { class: 'mono' }, p.name),
        h('td', { class: 'mono' }, s.checkpoint_id || '—'),
        h('td', null, s.model || '—'),
        h('td', null, s.device || '—'),
        h('td', { class: 'num' }, fmtValue(countOf(s.sessions))),
        h('td', null, loops || '—'),
        h('td', { class: 'num' }, fmtInt(s.requests)),
        h('td', { class: `num ${s.errors > 0 ? 'bad-text' : ''}` }, fmtInt(s.errors)),
        h('td', { class: 'num' }, fmtInt(s.swaps)),
        h('td', { class: 'num', 'data-testid': 'latency-p50' }, fmtNum(s.latency_p50_ms, 1)),
        h('td', { class: 'num', 'data-testid': 'latency-p99' }, fmtNum(s.latency_p99_ms, 1)),
        h('td', { class: 'num' }, fmtNum(s.mean_batch, 2)),
        h('td', null, staleBadge(p.age_s)));
    })));
}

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

function pageLive(root, scope) {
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

/* ======================================================================== *
 * Page: training
 * ======================================================================== */

const SPLIT_COLORS = { train: '#4ea1ff', val: '#ffb347', validation: '#ffb347', test: '#4fd18b' };

function pageTraining(root, scope) {
  const runsEl = h('div', { class: 'runs' }, h('div', { class: 'muted' }, 'Loading runs…'));
  const polEl = h('div', null, h('div', { class: 'muted' }, 'Loading…'));
  const evalsEl = h('div', { class: 'evals' }, h('div', { class: 'muted' }, 'Loading evaluations…'));
  const reportsEl = h('div', { class: 'reports' }, h('div', { class: 'muted' }, 'Loading reports…'));
  const page = h('div', { class: 'page training', 'data-testid': 'training-page' },
    h('div', { class: 'page-head' }, h('h1', null, 'Training')),
    section('Runs', { 'data-testid': 'runs' }, runsEl),
    section('Served policies', { 'data-testid': 'policies' }, polEl),
    section('Evaluations', { 'data-testid': 'evals' }, evalsEl),
    section('Experiment reports', { 'data-testid': 'reports' }, reportsEl));
  root.append(page);
  const loaded = { runs: false, evals: false };
  const markLoaded = (k) => { loaded[k] = true; if (loaded.runs && loaded.evals) page.setAttribute('data-loaded', 'true'); };

  scope.api('/api/runs').then((d) => {
    if (!scope.alive) return;
    const runs = Array.isArray(d && d.runs) ? d.runs : [];
    fill(runsEl, ...(runs.length ? runs.map((r) => runCard(scope, r)) : [h('div', { class: 'muted' }, 'No training runs found.')]));
    markLoaded('runs');
  }).catch((e) => {
    if (isAbort(e) || !scope.alive || e.status === 401) return;
    fill(runsEl, errorCard('Could not load training runs', e));
    markLoaded('runs');
  });

  scope.api('/api/evals').then((d) => {
    if (!scope.alive) return;
    const evals = Array.isArray(d && d.evals) ? d.evals : [];
    fill(evalsEl, ...(evals.length ? evals.map(evalCard) : [h('div', { class: 'muted' }, 'No evaluation results found.')]));
    markLoaded('evals');
  }).catch((e) => {
    if (isAbort(e) || !scope.alive || e.status === 401) return;
    fill(evalsEl, errorCard('Could not load evaluations', e));
    markLoaded('evals');
  });

  scope.api('/api/reports').then((d) => {
    if (!scope.alive) return;
    const reports = Array.isArray(d && d.reports) ? d.reports : [];
    fill(reportsEl, ...(reports.length ? reports.map(reportCard) : [h('div', { class: 'muted' }, 'No experiment report found (taco experiment writes report.md; pass its folder with --evals).')]));
  }).catch((e) => {
    if (isAbort(e) || !scope.alive || e.status === 401) return;
    fill(reportsEl, errorCard('Could not load experiment reports', e));
  });

  async function pollPolicies() {
    try {
      const d = await scope.api('/api/live');
      if (!scope.alive) return;
      fill(polEl, policiesTable(d && d.policies));
    } catch (e) {
      if (isAbort(e) || !scope.alive || e.status === 401) return;
      fill(polEl, errorCard('Could not load served policies', e));
    }
    scope.later(pollPolicies, 2000);
  }
  pollPolicies();
}

function runCard(scope, r) {
  const plotsEl = h('div', { class: 'loss-plots' }, h('div', { class: 'muted' }, 'Loading metrics…'));
  const last = r.last && typeof r.last === 'object' ? Object.entries(r.last).filter(([, v]) => typeof v === 'number') : [];
  const cks = Array.isArray(r.checkpoints) ? r.checkpoints : [];
  const el = h('div', { class: 'run card', 'data-testid': 'run', 'data-run': r.name },
    h('div', { class: 'run-head' }, h('h3', null, r.name), badge(r.algorithm || '?', 'info'), h('span', { class: 'muted' }, `step ${fmtInt(r.last_step)}`), h('span', { class: 'muted mono small' }, r.dir || '')),
    h('div', { class: 'run-body' },
      h('div', { class: 'run-side' },
        last.length ? h('div', { class: 'last-metrics' }, last.map(([k, v]) => h('div', { class: 'metric' }, h('span', { class: 'metric-k' }, k), h('span', { class: 'metric-v' }, fmtValue(v))))) : null,
        h('table', { class: 'grid compact', 'data-testid': 'checkpoints' },
          h('thead', null, h('tr', null, h('th', null, 'checkpoint'), h('th', { class: 'num' }, 'step'), h('th', { class: 'num' }, 'size'), h('th'))),
          h('tbody', null, cks.length ? cks.map((c) => h('tr', { 'data-testid': 'checkpoint' }, h('td', { class: 'mono' }, c.id), h('td', { class: 'num' }, fmtInt(c.step)), h('td', { class: 'num' }, fmtBytes(c.bytes)), h('td', null, c.latest ? badge('latest', 'good') : '')))
            : h('tr', null, h('td', { class: 'muted', colspan: '4' }, 'no checkpoints yet'))))),
      plotsEl));
  scope.api(`/api/runs/${enc(r.name)}/metrics?max_points=2000`).then((m) => {
    if (!scope.alive) return;
    fill(plotsEl);
    const rows = Array.isArray(m && m.rows) ? m.rows : [];
    const splits = Array.isArray(m && m.splits) && m.splits.length ? m.splits : [...new Set(rows.map((x) => x.split || 'train'))];
    const keys = Array.isArray(m && m.keys) ? m.keys : [];
    if (!keys.length || !rows.length) { plotsEl.append(h('div', { class: 'muted' }, 'No metrics logged yet.')); return; }
    const bySplit = new Map(splits.map((s) => [s, rows.filter((x) => (x.split || 'train') === s).sort((a, b) => a.step - b.step)]));
    for (const key of keys) {
      const series = [];
      splits.forEach((s, i) => {
        const xs = [];
        const ys = [];
        for (const row of bySplit.get(s)) {
          if (!(key in row) || !isNum(row.step)) continue;
          xs.push(row.step);
          ys.push(isNum(row[key]) ? row[key] : null);
        }
        if (xs.length) series.push({ label: s, x: xs, y: ys, color: SPLIT_COLORS[s] || PALETTE[(i + 3) % PALETTE.length], width: 1.5 });
      });
      if (!series.length) continue;
      const p = makePlot({ title: key, testid: 'loss-plot', series, height: 110, xInt: true });
      p.el.setAttribute('data-key', key);
      plotsEl.append(p.el);
      scope.defer(p.destroy);
    }
  }).catch((e) => {
    if (isAbort(e) || !scope.alive || e.status === 401) return;
    fill(plotsEl, errorCard(`Metrics of ${r.name} failed`, e));
  });
  return el;
}

function evalCard(ev) {
  return h('div', { class: 'eval card', 'data-testid': 'eval', 'data-name': ev.name },
    h('div', { class: 'run-head' }, h('h3', null, ev.name || 'eval'), h('span', { class: 'muted mono small' }, ev.path || '')),
    ev.markdown ? markdownToDom(String(ev.markdown)) : h('div', { class: 'muted' }, 'no markdown tables'),
    ev.json ? h('details', null, h('summary', null, 'eval.json'), h('pre', { class: 'json' }, JSON.stringify(ev.json, null, 1))) : null);
}

function reportCard(r) {
  const plots = new Set(Array.isArray(r.plots) ? r.plots : []);
  // Only the plots the server listed; anything else in the markdown is not fetched.
  const imageUrl = (rel) => {
    const file = String(rel).replace(/^plots\//, '');
    return plots.has(file) ? `/api/reports/${encodeURIComponent(r.name)}/plots/${encodeURIComponent(file)}` : null;
  };
  return h('div', { class: 'report card', 'data-testid': 'report', 'data-name': r.name },
    h('div', { class: 'run-head' }, h('h3', null, r.name || 'report'), h('span', { class: 'muted mono small' }, r.path || '')),
    ...(Array.isArray(r.verdicts) ? r.verdicts.map((v) => h('div', { class: 'verdict', 'data-testid': 'verdict' }, v)) : []),
    h('details', { open: '' }, h('summary', null, 'report.md'), markdownToDom(String(r.markdown || ''), imageUrl)));
}

/* ---- a small markdown renderer: headings, pipe tables, paragraphs, **bold**, `code` ---- */

function inlineMd(text) {
  const out = [];
  const re = /\*\*(.+?)\*\*|`([^`]+)`/g;
  let last = 0;
  let m;
  while ((m = re.exec(text))) {
    if (m.index > last) out.push(text.slice(last, m.index));
    out.push(m[1] !== undefined ? h('strong', null, ...inlineMd(m[1])) : h('code', null, m[2]));
    last = re.lastIndex;
  }
  if (last < text.length) out.push(text.slice(last));
  return out;
}

function splitRow(line) {
  let s = line.trim();
  if (s.startsWith('|')) s = s.slice(1);
  if (s.endsWith('|') && !s.endsWith('\\|')) s = s.slice(0, -1);
  const cells = [];
  let cur = '';
  for (let i = 0; i < s.length; i++) {
    const ch = s[i];
    if (ch === '\\' && s[i + 1] === '|') { cur += '|'; i++; continue; }
    if (ch === '|') { cells.push(cur.trim()); cur = ''; continue; }
    cur += ch;
  }
  cells.push(cur.trim());
  return cells;
}

function markdownTable(lines) {
  const rows = lines.map(splitRow);
  const head = rows[0];
  let body = rows.slice(1);
  let aligns = [];
  if (body.length && body[0].every((c) => /^:?-+:?$/.test(c))) {
    aligns = body[0].map((c) => (c.endsWith(':') ? (c.startsWith(':') ? 'center' : 'right') : ''));
    body = body.slice(1);
  }
  const numeric = (c) => /^[-+]?[\d.,]+\s*(%|ms|s)?(\s*\([\d.,]+\))?$/.test(c.replace(/\*/g, ''));
  // a column is numeric when most of its body cells are
  const numCol = head.map((_, i) => body.length > 0 && body.filter((r) => numeric(r[i] ?? '')).length * 2 > body.length);
  const cell = (tag, c, i) => h(tag, { class: aligns[i] === 'right' || numCol[i] ? 'num' : aligns[i] === 'center' ? 'center' : '' }, ...inlineMd(c));
  return h('table', { class: 'grid md-table', 'data-testid': 'eval-table' },
    h('thead', null, h('tr', null, head.map((c, i) => cell('th', c, i)))),
    h('tbody', null, body.map((r) => h('tr', null, head.map((_, i) => cell('td', r[i] ?? '', i))))));
}

function markdownToDom(md, imageUrl) {
  const out = h('div', { class: 'md' });
  const lines = md.split(/\r?\n/);
  let para = [];
  const flush = () => { if (para.length) { out.append(h('p', null, ...inlineMd(para.join(' ')))); para = []; } };
  for (let i = 0; i < lines.length;) {
    const t = lines[i].trim();
    if (!t) { flush(); i++; continue; }
    const hm = t.match(/^(#{1,6})\s+(.*)$/);
    if (hm) { flush(); out.append(h(`h${Math.min(6, hm[1].length + 1)}`, { class: 'md-h' }, ...inlineMd(hm[2]))); i++; continue; }
    const im = imageUrl && t.match(/^!\[([^\]]*)\]\(([^)]+)\)$/);
    if (im) {
      flush();
      const src = imageUrl(im[2]);
      if (src) out.append(h('img', { class: 'md-img', src, alt: im[1], loading: 'lazy', 'data-testid': 'report-plot' }));
      i++;
      continue;
    }
    if (t.startsWith('|')) {
      flush();
      const block = [];
      while (i < lines.length && lines[i].trim().startsWith('|')) block.push(lines[i++]);
      out.append(h('div', { class: 'table-wrap' }, markdownTable(block)));
      continue;
    }
    para.push(t);
    i++;
  }
  flush();
  return out;
}

/* ======================================================================== *
 * Boot
 * ======================================================================== */

async function boot() {
  window.addEventListener('popstate', () => route());
  document.addEventListener('click', onLinkClick);
  try {
    state.info = await api('/api/info');
  } catch (e) {
    if (e.status === 401) return; // the login form is up
    state.infoError = e;
  }
  renderServerInfo();
  route();
}

boot().catch((e) => {
  const root = mainEl();
  if (root) fill(root, errorCard('The dashboard failed to start', e));
});
