// Page: training (/training): the runs with their checkpoints and loss curves, the served
// policies, the evaluations and the experiment reports (pages/reports.js draws those two).

import { badge, errorCard, fill, h, section } from '../dom.js';
import { enc, fmtBytes, fmtInt, fmtValue, isAbort, isNum } from '../format.js';
import { PALETTE, makePlot } from '../plot.js';
import { policiesTable } from '../policies.js';
import { evalCard, reportCard } from './reports.js';

const SPLIT_COLORS = { train: '#4ea1ff', val: '#ffb347', validation: '#ffb347', test: '#4fd18b' };

export function pageTraining(root, scope) {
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
