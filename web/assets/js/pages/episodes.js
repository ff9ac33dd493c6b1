// Page: the episode list (/): text, date, success and flag filters, the sortable table, stats
// and the duration histogram, multi-select with bulk curation. The filters live in the query.

import { badge, errorCard, fill, h } from '../dom.js';
import { COLUMNS, FLAG_MODES, KNOWN_FLAGS, compareBy, episodeHref, histogramOf, rowFlags, rowKey } from '../episode-fields.js';
import { fmtBytes, fmtInt, isAbort, isNum } from '../format.js';
import { fmtTick, makePlot } from '../plot.js';
import { navigate, state } from '../scope.js';

export function pageBrowser(root, scope) {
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
