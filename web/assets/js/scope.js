// Page scopes and what the pages share: the server's info (state), the main element, the scope
// whose fetches, timers and listeners end when its page is left, and navigate() (History API),
// which hands the new location to the router that router.js sets with onNavigate.

import { api } from './api.js';

let router = () => {};

/** The function that renders the current location (router.js's route). */
export function onNavigate(fn) {
  router = fn;
}

export const state = { info: null, lastBrowserSearch: '' };
let currentScope = null;

export function mainEl() {
  return document.getElementById('main');
}

/** Everything a page starts (fetches, timers, listeners) ends when the page is left. */
function makeScope() {
  const ac = new AbortController();
  const timers = new Set();
  const cleanups = [];
  const scope = {
    alive: true,
    signal: ac.signal,
    api: (path, opts = {}) => api(path, { ...opts, signal: ac.signal }),
    later(fn, ms) {
      const id = setTimeout(() => { timers.delete(id); if (scope.alive) fn(); }, ms);
      timers.add(id);
      return id;
    },
    cancel(id) { clearTimeout(id); timers.delete(id); },
    on(target, ev, fn, opt) {
      target.addEventListener(ev, fn, opt);
      cleanups.push(() => target.removeEventListener(ev, fn, opt));
    },
    defer(fn) { cleanups.push(fn); },
    close() {
      if (!scope.alive) return;
      scope.alive = false;
      ac.abort();
      for (const id of timers) clearTimeout(id);
      timers.clear();
      for (const fn of cleanups.splice(0)) { try { fn(); } catch { /* ignore */ } }
    },
  };
  return scope;
}

export function teardownPage() {
  if (currentScope) currentScope.close();
  currentScope = null;
}

export function navigate(url, replace = false) {
  if (replace) history.replaceState(null, '', url);
  else if (url !== location.pathname + location.search) history.pushState(null, '', url);
  router();
  window.scrollTo(0, 0);
}

/** Ends the current page's scope and starts the next page's. */
export function newScope() {
  teardownPage();
  currentScope = makeScope();
  return currentScope;
}
