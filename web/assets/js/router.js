// The router: which page renders which path, and the click handler that turns same-origin links
// into History API navigation.

import { errorCard, fill, h } from './dom.js';
import { loginShown } from './login.js';
import { pageEpisode } from './pages/episode.js';
import { pageBrowser } from './pages/episodes.js';
import { pageLive } from './pages/live.js';
import { pageTraining } from './pages/training.js';
import { mainEl, navigate, newScope } from './scope.js';

export function route() {
  if (loginShown) return;
  const scope = newScope();
  const root = mainEl();
  fill(root);
  const path = location.pathname.replace(/\/+$/, '') || '/';
  let m;
  let name = '';
  try {
    if (path === '/' || path === '/index.html') { name = 'episodes'; pageBrowser(root, scope); }
    else if ((m = path.match(/^\/episodes\/([^/]+)\/([^/]+)$/))) { name = 'episodes'; pageEpisode(root, scope, decodeURIComponent(m[1]), decodeURIComponent(m[2])); }
    else if (path === '/live') { name = 'live'; pageLive(root, scope); }
    else if (path === '/training') { name = 'training'; pageTraining(root, scope); }
    else root.append(errorCard('Not found', { message: `There is no page at ${path}.` }, h('a', { href: '/' }, '← Episodes')));
  } catch (e) {
    fill(root, errorCard('This page failed', e));
  }
  for (const a of document.querySelectorAll('.nav a[data-route]')) a.classList.toggle('active', a.dataset.route === name);
  document.title = `taco web — ${name || 'not found'}`;
}

export function onLinkClick(e) {
  if (e.defaultPrevented || e.button !== 0 || e.metaKey || e.ctrlKey || e.shiftKey || e.altKey) return;
  const a = e.target.closest && e.target.closest('a[href]');
  if (!a || a.target || a.hasAttribute('download')) return;
  const url = new URL(a.href, location.href);
  if (url.origin !== location.origin || url.pathname.startsWith('/api/') || url.pathname.startsWith('/assets/')) return;
  e.preventDefault();
  navigate(url.pathname + url.search);
}
