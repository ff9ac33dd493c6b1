// Canvas plotting: one line-plot function for the episode plots, the loss curves and the
// duration histogram, the cursor overlay, and makePlot (legend, cursor, click/drag seeking).

import { h } from './dom.js';
import { clamp, fmtValue, isNum } from './format.js';

export const PAD = { l: 52, r: 12, t: 8, b: 20 };
export const PALETTE = ['#4ea1ff', '#ff7a59', '#4fd18b', '#f5c542', '#c77dff', '#3fd0d4', '#ff5fa2', '#a3e635',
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

export function niceStep(span, n) {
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

export function fmtTick(v, step) {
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
 * xRange, yRange, xFmt, yFmt, xInt, yInt, pad, empty}. Returns the transform used (for cursors and seeking).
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
export function indexAt(xs, t) {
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
export function makePlot(o) {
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
  /** Swap the data (same legend): the histogram when the filter changes, the episode plots when more data arrives. */
  function setData(list, xRange) {
    const hidden = new Set(series.filter((x) => x.hidden).map((x) => x.label));
    series = prep(list).map((x) => (x.hidden === undefined && hidden.has(x.label) ? { ...x, hidden: true } : x));
    if (xRange) o.xRange = xRange;
    redraw();
  }
  return { el, redraw, setCursor, setData, destroy: () => ro.disconnect() };
}
