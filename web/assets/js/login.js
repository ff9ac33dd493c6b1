// The sign-in form, shown in place of the page when the server answers 401: it posts the token
// to /api/login (which sets the cookie), stores it, and reloads.

import { TOKEN_KEY, api, metaToken, storedToken } from './api.js';
import { fill, h } from './dom.js';
import { mainEl, teardownPage } from './scope.js';

export let loginShown = false;

export function showLogin(err) {
  if (loginShown) return;
  loginShown = true;
  teardownPage();
  const hadToken = !!storedToken() && !metaToken();
  const input = h('input', { type: 'password', 'data-testid': 'login-token', placeholder: 'access token', autocomplete: 'current-password', spellcheck: 'false' });
  const msg = h('div', { class: 'login-msg', 'data-testid': 'login-msg' },
    hadToken ? 'The stored token was refused; give the current one.' : 'This server needs its access token (printed by `taco web`).');
  const button = h('button', { type: 'submit', class: 'btn primary', 'data-testid': 'login-submit' }, 'Sign in');
  const form = h('form', {
    class: 'card login', 'data-testid': 'login',
    onsubmit: async (e) => {
      e.preventDefault();
      const token = input.value.trim();
      if (!token) return;
      button.disabled = true;
      try {
        await api('/api/login', { method: 'POST', body: { token }, auth: false, noLogin: true });
        try { localStorage.setItem(TOKEN_KEY, token); } catch { /* private mode: the cookie still works */ }
        location.reload();
      } catch (e2) {
        msg.textContent = e2.status === 401 || e2.status === 403 ? 'Wrong token.' : e2.message;
        msg.classList.add('bad');
        button.disabled = false;
      }
    },
  }, h('h2', null, 'Sign in to taco web'), msg, input, button,
  err && err.message ? h('div', { class: 'muted small' }, `server said: ${err.message}`) : null);
  fill(mainEl(), form);
  input.focus();
}
