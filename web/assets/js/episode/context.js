// What every part of the episode view shares: the episode, its API base, its views and rates,
// and the playback clock. The parts read ctx.view and ctx.clock live (a view switch changes them).

import { clamp } from '../format.js';

// Long episodes: a sampled answer is asked again with back-off up to this delay, for this long.
export const POLL_MAX_MS = 8000;
export const POLL_FOR_MS = 120_000;

/** The context of one episode page; ?view= and ?t= of the URL pick the first view and time. */
export function episodeContext(scope, ep, base) {
  const params = new URLSearchParams(location.search);
  const views = Array.isArray(ep.views) && ep.views.length ? ep.views : ['raw'];
  const view = views.includes(params.get('view')) ? params.get('view') : views[0];
  const duration = Math.max(0, Number(ep.duration_s) || 0);
  const rateOf = (v) => Number(ep.rates_hz && ep.rates_hz[v]) || (v === 'raw' ? Number(ep.target_hz) : parseFloat(v)) || 30;
  const startT = parseFloat(params.get('t'));
  const clock = { t: clamp(Number.isFinite(startT) ? startT : 0, 0, duration), playing: false, speed: 1, rate: rateOf(view) };
  return { scope, ep, base, views, view, duration, rateOf, clock };
}
