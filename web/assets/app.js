// taco web — the dashboard's browser front end; this is its entry module (index.html loads it).
// Native ES modules under /assets/js/, embedded in the server like this file: no libraries, no
// build step, no external requests (it works offline). The API it talks to is the /api/ routes
// of web/src/app.rs.
//
//   js/format.js, js/dom.js        value formatting; the h() element helper and small widgets
//   js/api.js, js/login.js         the one fetch wrapper; the sign-in form on a 401
//   js/scope.js, js/router.js      page scopes and navigation; which page renders which path
//   js/plot.js, js/markdown.js     canvas plots; the markdown of evaluations and reports
//   js/episode-fields.js           what the list and the episode view share about an episode
//   js/pages/*.js                  one module per page: episodes, episode, live, training, reports
//   js/episode/*.js                the parts of the episode page
//   js/policies.js                 the served-policies table of the live and training pages

import { api, onUnauthorized } from './js/api.js';
import { badge, errorCard, fill, h } from './js/dom.js';
import { showLogin } from './js/login.js';
import { onLinkClick, route } from './js/router.js';
import { mainEl, onNavigate, state } from './js/scope.js';

onUnauthorized(showLogin);
onNavigate(route);

function renderServerInfo() {
  const el = document.getElementById('server-info');
  if (!el) return;
  const i = state.info;
  if (!i) { fill(el, state.infoError ? badge('server info unavailable', 'warn', { title: state.infoError.message }) : ''); return; }
  fill(el,
    i.read_only ? badge('read-only', 'warn', { title: 'curation edits are refused by this server' }) : null,
    i.remote ? badge('remote', 'info') : null,
    h('span', { class: 'muted' }, `v${i.version || '?'}`),
    Array.isArray(i.datasets) && i.datasets.length ? h('span', { class: 'muted' }, i.datasets.join(', ')) : null,
  );
}

async function boot() {
  window.addEventListener('popstate', () => route());
  document.addEventListener('click', onLinkClick);
  try {
    state.info = await api('/api/info');
  } catch (e) {
    if (e.status === 401) return; // the login form is up
    state.infoError = e;
  }
  renderServerInfo();
  route();
}

boot().catch((e) => {
  const root = mainEl();
  if (root) fill(root, errorCard('The dashboard failed to start', e));
});
