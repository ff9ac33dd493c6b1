// A small markdown renderer for evaluation tables and experiment reports: headings, pipe
// tables, paragraphs, **bold**, `code`, and images the caller allows.

import { h } from './dom.js';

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

export function markdownToDom(md, imageUrl) {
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
