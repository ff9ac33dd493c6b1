// The one fetch wrapper: the access token (the page's meta tag or the one stored at sign-in),
// JSON bodies, and the server's error shape as ApiError. A 401 calls the handler set with
// onUnauthorized (the entry module sets the sign-in form).

import { isAbort } from './format.js';

let unauthorized = () => {};

/** What a 401 answer does (unless the call says noLogin): app.js opens the sign-in form. */
export function onUnauthorized(fn) {
  unauthorized = fn;
}

export const TOKEN_KEY = 'taco-token';

export function metaToken() {
  const m = document.querySelector('meta[name="taco-token"]');
  const v = m ? (m.getAttribute('content') || '').trim() : '';
  return v && v !== '{{TOKEN}}' ? v : '';
}

export function storedToken() {
  try { return localStorage.getItem(TOKEN_KEY) || ''; } catch { return ''; }
}

function authToken() {
  return metaToken() || storedToken();
}

export class ApiError extends Error {
  constructor(message, status, kind) {
    super(message);
    this.name = 'ApiError';
    this.status = status;
    this.kind = kind;
  }
}

/**
 * fetch() with the Authorization header, JSON bodies and the server's error shape.
 * opts: method, body (JSON-encoded), signal, raw (return the Response), auth (false: no header),
 * noLogin (a 401 does not open the login form).
 */
export async function api(path, opts = {}) {
  const headers = {};
  const token = opts.auth === false ? '' : authToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  const init = { method: opts.method || 'GET', headers, signal: opts.signal, credentials: 'same-origin' };
  if (opts.body !== undefined) {
    headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(opts.body);
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (e) {
    if (isAbort(e)) throw e;
    throw new ApiError(`network error: ${e && e.message ? e.message : e}`, 0, 'network');
  }
  if (!res.ok) {
    let message = '';
    let kind;
    try {
      const text = await res.text();
      try {
        const j = JSON.parse(text);
        message = j && j.error ? String(j.error) : '';
        kind = j && j.kind;
      } catch {
        message = text.slice(0, 300);
      }
    } catch (e) {
      if (isAbort(e)) throw e;
    }
    const err = new ApiError(message || `${res.status} ${res.statusText || 'error'}`, res.status, kind);
    if (res.status === 401 && !opts.noLogin) unauthorized(err);
    throw err;
  }
  if (opts.raw) return res;
  if (res.status === 204) return null;
  const text = await res.text();
  if (!text) return null;
  try {
    return JSON.parse(text);
  } catch {
    throw new ApiError(`bad JSON from ${path}`, res.status, 'internal');
  }
}
