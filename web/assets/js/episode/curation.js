// The episode view's curation panel: tag chips, success, notes and excluded, each edit a PATCH
// queued after the one before; the server's answer is the truth shown.

import { errorCard, fill, h, section } from '../dom.js';
import { isAbort } from '../format.js';
import { state } from '../scope.js';

/** Curation panel: tag chips, success, notes, excluded; PATCHes serialised one after another. */
export function buildCuration(scope, ep, base, onSummary) {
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
