// The training page's evaluation and experiment-report cards: their markdown tables, verdicts
// and plots (only the plots the server lists are fetched).

import { h } from '../dom.js';
import { markdownToDom } from '../markdown.js';

export function evalCard(ev) {
  return h('div', { class: 'eval card', 'data-testid': 'eval', 'data-name': ev.name },
    h('div', { class: 'run-head' }, h('h3', null, ev.name || 'eval'), h('span', { class: 'muted mono small' }, ev.path || '')),
    ev.markdown ? markdownToDom(String(ev.markdown)) : h('div', { class: 'muted' }, 'no markdown tables'),
    ev.json ? h('details', null, h('summary', null, 'eval.json'), h('pre', { class: 'json' }, JSON.stringify(ev.json, null, 1))) : null);
}

export function reportCard(r) {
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
