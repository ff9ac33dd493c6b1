// Page: one episode (/episodes/{dataset}/{id}): loads its summary, then puts together the
// parts under js/episode/ — header, player with its cameras, plots, events lane and list,
// curation and facts panels — and switches the view (raw or a derived rate) for all of them.

import { errorCard, fill, h, section } from '../dom.js';
import { makeCameras } from '../episode/cameras.js';
import { episodeContext } from '../episode/context.js';
import { buildCuration } from '../episode/curation.js';
import { makeEvents } from '../episode/events.js';
import { infoPanel, makeHeader } from '../episode/header.js';
import { makePlayer } from '../episode/player.js';
import { makeSeries } from '../episode/series.js';
import { enc, isAbort } from '../format.js';
import { state } from '../scope.js';

export function pageEpisode(root, scope, dataset, id) {
  const base = `/api/episodes/${enc(dataset)}/${enc(id)}`;
  const back = h('a', { href: `/${state.lastBrowserSearch}`, class: 'back' }, '← Episodes');
  root.append(h('div', { class: 'loading' }, `Loading ${dataset}/${id}…`));
  scope.api(base).then((ep) => {
    if (!scope.alive) return;
    fill(root);
    buildEpisode(root, scope, ep || {}, base, back, dataset, id);
  }).catch((e) => {
    if (isAbort(e) || !scope.alive || e.status === 401) return;
    const title = e.kind === 'broken' || e.status === 422 ? `Episode ${dataset}/${id} cannot be read`
      : e.status === 404 ? `Episode ${dataset}/${id} not found` : `Episode ${dataset}/${id}`;
    fill(root, h('div', { class: 'page' }, back, errorCard(title, e)));
  });
}

function buildEpisode(root, scope, ep, base, back, dataset, id) {
  const ctx = episodeContext(scope, ep, base);
  const seek = (t, commit) => { player.pause(); player.setTime(t, commit); };
  const cameras = makeCameras(ctx);
  const player = makePlayer(ctx, cameras.el, {
    onTime: (t) => { series.setCursor(t); events.setCursor(t); cameras.pump(); series.maybeDetail(); },
    onView: setView,
  });
  const series = makeSeries(ctx, seek);
  const events = makeEvents(ctx, (t) => seek(t, true));
  const header = makeHeader(ep, back, dataset, id);
  const curation = buildCuration(scope, ep, base, (summary) => header.render(summary));

  root.append(h('div', { class: 'page episode', 'data-testid': 'episode-page', 'data-episode-id': ep.id || id, 'data-dataset': ep.dataset || dataset },
    header.el,
    h('div', { class: 'ep-body' },
      h('div', { class: 'ep-main' }, player.el,
        section('Time series', { class: 'panel plots-panel' }, series.note, series.el,
          h('div', { class: 'lane-row' }, h('span', { class: 'lane-label' }, 'events'), events.lane))),
      h('div', { class: 'ep-side' }, curation.el, infoPanel(ep, base), events.panel))));
  header.render(ep);

  function setView(v) {
    if (v === ctx.view || !ctx.views.includes(v)) return;
    ctx.view = v;
    ctx.clock.rate = ctx.rateOf(v);
    player.markView();
    cameras.build();
    series.load();
    player.renderTime();
    player.scheduleUrl();
  }

  player.markView();
  cameras.build();
  events.render();
  events.load();
  series.load();
  player.renderTime();
}
