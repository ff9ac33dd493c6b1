// The episode view's time-series plots, one per group of the current view, with the cursor at
// the clock's time and click/drag seeking.
//
// A long episode first answers `complete: false` (a sample) while the server reads the whole
// file in the background: re-ask the same URL with back-off until it is complete, and meanwhile
// fetch a full-resolution window around the cursor and draw it over the sample.

import { errorCard, fill, h } from '../dom.js';
import { enc, isAbort, isNum } from '../format.js';
import { fmtTick, indexAt, makePlot } from '../plot.js';
import { POLL_FOR_MS, POLL_MAX_MS } from './context.js';

const DETAIL_HALF_S = 15;

/** The plots of an episode; ctx: episodeContext(); onSeek(t, commit) when a plot is clicked or dragged. */
export function makeSeries(ctx, onSeek) {
  const { scope, base, duration, clock } = ctx;
  const plotsEl = h('div', { class: 'plots', 'data-testid': 'plots' });
  const seriesNote = h('div', { class: 'series-note muted' });
  let plots = [];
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
    const url = `${base}/series?view=${enc(ctx.view)}&from_s=0&to_s=${duration.toFixed(3)}&max_points=2000`;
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
        fill(plotsEl, errorCard(`Time series (${ctx.view}) failed`, e));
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
    const url = `${base}/series?view=${enc(ctx.view)}&from_s=${from.toFixed(3)}&to_s=${to.toFixed(3)}&max_points=2000`;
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
        onSeek,
        valueAt: (ser, t) => { const i = indexAt(ser.x, t); return i >= 0 ? ser.y[i] : null; },
      });
      p.el.setAttribute('data-group', g.name);
      plots.push(p);
      plotsEl.append(p.el);
      p.setCursor(clock.t);
    }
  }

  /** Puts every plot's cursor at t (and data-cursor-t on the plots' element). */
  function setCursor(t) {
    plotsEl.setAttribute('data-cursor-t', t.toFixed(3));
    for (const p of plots) p.setCursor(t);
  }

  scope.defer(() => { for (const p of plots) p.destroy(); });

  return { el: plotsEl, note: seriesNote, load: loadSeries, maybeDetail, setCursor };
}
