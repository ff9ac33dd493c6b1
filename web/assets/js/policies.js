// The served-policies table (the policy servers' status on the bus), shown by the live and the
// training pages.

import { h, staleBadge } from './dom.js';
import { countOf, fmtInt, fmtNum, fmtValue } from './format.js';

export function policiesTable(policies) {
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
