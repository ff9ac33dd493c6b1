// The episode view's player: the playback clock (play, pause, frame steps, speed, the
// scrubber), its controls and keyboard shortcuts, and ?t= / ?view= in the URL. Each new time
// goes to hooks.onTime (cursors, cameras, plots), a click on the view toggle to hooks.onView.

import { h } from '../dom.js';
import { clamp } from '../format.js';

const SPEEDS = [0.25, 0.5, 1, 2, 4];

/** The player around `camsEl` (the camera tiles); ctx: episodeContext(). */
export function makePlayer(ctx, camsEl, hooks) {
  const { scope, views, duration, rateOf, clock } = ctx;
  let scrubbing = false;
  let raf = 0;
  let lastTs = 0;
  let urlTimer = 0;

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
    onclick: (e) => { e.currentTarget.blur(); hooks.onView(v); },
  }, v === 'raw' ? `raw ${rateOf(v)} Hz` : v)));
  const player = h('section', { class: 'player panel', 'data-testid': 'player', 'data-playing': 'false', 'data-duration': duration.toFixed(3) },
    camsEl,
    h('div', { class: 'controls' }, stepBack, playBtn, stepFwd, speedSel, scrubber, timeLabel, frameLabel, views.length > 1 ? viewToggle : h('span', { class: 'muted' }, ctx.view)));

  function renderTime() {
    const t = clock.t;
    const ts = t.toFixed(3);
    player.setAttribute('data-t', ts);
    if (!scrubbing) scrubber.value = String(t);
    timeLabel.textContent = `${ts} / ${duration.toFixed(3)} s`;
    frameLabel.textContent = `#${Math.round(t * clock.rate)}`;
    hooks.onTime(t);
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
      if (views.length > 1 || ctx.view !== 'raw') p.set('view', ctx.view); else p.delete('view');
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
  scope.defer(() => { if (raf) cancelAnimationFrame(raf); });

  /** Shows the current view and its rate on the player and the view toggle. */
  function markView() {
    player.setAttribute('data-rate', String(clock.rate));
    player.setAttribute('data-view', ctx.view);
    for (const b of viewToggle.querySelectorAll('[data-view]')) b.classList.toggle('active', b.dataset.view === ctx.view);
  }

  return { el: player, renderTime, setTime, pause, scheduleUrl, markView };
}
