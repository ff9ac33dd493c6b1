// The episode view's events: their markers on the lane under the plots and their list beside
// them, each seeking to its time on click; a long episode's sampled events are asked again.

import { fill, h, section } from '../dom.js';
import { clamp, fmtValue, isAbort } from '../format.js';
import { PAD } from '../plot.js';
import { POLL_FOR_MS, POLL_MAX_MS } from './context.js';

const EVENT_COLORS = {
  engaged: '#4fd18b', released: '#7d8699', record_start: '#ff5f5f', record_stop: '#ff9f5f', clamped: '#f5c542',
  frozen: '#c77dff', drop: '#ff5fa2', calibrated: '#4ea1ff', discard_last: '#ff3b3b',
};

/** The events lane and list of an episode; ctx: episodeContext(); onSeek(t) when one is clicked. */
export function makeEvents(ctx, onSeek) {
  const { scope, ep, base, duration } = ctx;
  const laneCursor = h('div', { class: 'lane-cursor' });
  const lane = h('div', { class: 'events-lane', 'data-testid': 'events-lane', style: { marginLeft: `${PAD.l}px`, marginRight: `${PAD.r}px` } }, laneCursor);
  const evList = h('div', { class: 'event-list' });
  const panel = section(`Events (${(ep.events || []).length})`, { 'data-testid': 'event-list' }, evList);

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
        onclick: (e) => { e.currentTarget.blur(); onSeek(t); },
      });
    });
    fill(lane, laneCursor, ...markers);
    const title = evList.parentElement && evList.parentElement.querySelector('.panel-title');
    if (title) title.textContent = `Events (${evs.length}${ep.events_complete === false ? ', sampled' : ''})`;
    fill(evList, evs.length ? h('table', { class: 'grid compact' }, h('tbody', null, evs.map((ev) => {
      const t = Number(ev.t_s) || 0;
      return h('tr', { class: 'clickable', onclick: () => { onSeek(t); } },
        h('td', { class: 'num' }, t.toFixed(2)),
        h('td', null, h('span', { class: 'dot', style: { background: EVENT_COLORS[ev.kind] || '#aab' } }), ev.kind),
        h('td', { class: 'muted' }, ev.label || ''));
    }))) : h('div', { class: 'muted' }, 'none'));
  }

  /** Puts the lane's cursor at t. */
  function setCursor(t) {
    laneCursor.style.left = `${duration > 0 ? (t / duration) * 100 : 0}%`;
  }

  return { lane, panel, render: renderEvents, load: loadEvents, setCursor };
}
