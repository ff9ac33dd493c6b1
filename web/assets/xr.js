/**
 * taco xr — the headset page of the WebXR teleop link (web/XR.md).
 *
 * Flow: GET /api/xr/auth → token form (POST /api/login sets the HttpOnly cookie) when needed →
 * robot / hand / camera choice → "Enter XR" (immersive-ar for passthrough when supported, else
 * immersive-vr; `local-floor`) → one WebSocket /api/xr/ws?robot=R: `hello` once, then one
 * `sample` per XR frame (the chosen hand's gripSpace pose in local-floor, y up, with the
 * xr-standard gamepad), every `ping` answered with a `pong` at once. The page validates and
 * clamps nothing: the server does, and `taco teleop` does the rest.
 *
 * Immersive sessions show no DOM, so the HUD (teleop state and instructions, recording and
 * episode timer, last safety intervention, link counters) is drawn into a 2D canvas, uploaded
 * as a WebGL texture and shown on a quad 0.6 m in front of the viewer; an optional second quad
 * shows the newest JPEG of one live camera (the next frame is fetched only once the previous one
 * is decoded, so there is never a backlog). The same HUD is mirrored in the DOM.
 *
 * A closed socket stops the samples and is shown; reconnecting is a button (or B / Y inside the
 * headset), never automatic. `window.tacoXr` is a small debug / test handle.
 */
'use strict';

(() => {
  const $ = (id) => document.getElementById(id);
  const params = new URLSearchParams(location.search);
  const SEND_BACKLOG_BYTES = 4096;
  const HUD_W = 1024;
  const HUD_H = 512;
  const INSTRUCTIONS = {
    uncalibrated: "Calibrate: press grip, move the controller >= 5 cm along the robot's +x, press A",
    calibrating: 'Move along the robot\'s +x, then press A',
    idle: 'Hold grip to drive - A: start/stop recording - hold A 2 s: discard last',
    engaged: 'Driving - release grip to stop',
  };

  /** Page state: what the HUD shows and what the test reads. */
  const state = {
    phase: 'start', // start | login | ready | entering | xr
    link: 'closed', // closed | connecting | open | busy | taken_over
    robot: '',
    hand: params.get('hand') === 'left' ? 'left' : 'right',
    mode: 'inline',
    session: 0,
    closeCode: null,
    closeReason: '',
    message: '',
    lastRefused: null,
    fps: 0,
    maxFrameGapMs: 0, // the longest time between two XR frames (hitches)
  };
  const counters = { sent: 0, held: 0, frames: 0, pings: 0, pongs: 0, statuses: 0, refused: 0, invalidPoses: 0 };
  const xr = { session: null, space: null, gl: null, prog: null, hudTex: null, camTex: null, quad: null };
  let socket = null;
  let lastStatus = null;
  let seq = 0;
  let hudDirty = true;
  let bDown = false;
  let camera = { stream: '', bitmap: null, uploaded: false, aspect: 4 / 3, gen: 0 };
  const hudCanvas = document.createElement('canvas');
  hudCanvas.width = HUD_W;
  hudCanvas.height = HUD_H;

  window.tacoXr = {
    state, counters,
    get lastStatus() { return lastStatus; },
    get socket() { return socket; },
    get session() { return xr.session; },
    connect: (opts) => connect(opts || {}),
    /** Sends one raw text frame on the open socket (debugging the server's refusals). */
    sendRaw: (text) => { if (socket && socket.readyState === WebSocket.OPEN) socket.send(text); },
  };

  // ---- HTTP ---------------------------------------------------------------------------------

  async function getJson(path) {
    const r = await fetch(path, { credentials: 'same-origin', cache: 'no-store' });
    if (!r.ok) throw new Error(`${path}: HTTP ${r.status}`);
    return r.json();
  }

  function setMsg(id, text, kind) {
    const el = $(id);
    el.textContent = text || '';
    el.className = `msg ${kind || ''}`;
  }

  async function start() {
    try {
      const r = await fetch('/api/xr/auth', { credentials: 'same-origin', cache: 'no-store' });
      // A dashboard whose reads need the token may answer 401 for "not yet".
      if (!r.ok && r.status !== 401) throw new Error(`/api/xr/auth: HTTP ${r.status}`);
      const auth = r.ok ? await r.json() : { authorized: false };
      if (!auth.authorized) {
        state.phase = 'login';
        $('login').hidden = false;
        $('token').focus();
        return;
      }
    } catch (e) {
      setMsg('login-msg', `cannot reach taco web: ${e.message}`, 'bad');
      $('login').hidden = false;
      return;
    }
    await setup();
  }

  $('login-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    setMsg('login-msg', 'logging in...');
    try {
      const r = await fetch('/api/login', {
        method: 'POST',
        credentials: 'same-origin',
        headers: { 'content-type': 'application/json' },
        body: JSON.stringify({ token: $('token').value }),
      });
      if (r.status === 401) { setMsg('login-msg', 'wrong token', 'bad'); return; }
      if (!r.ok) { setMsg('login-msg', `login failed: HTTP ${r.status}`, 'bad'); return; }
      $('token').value = '';
      $('login').hidden = true;
      setMsg('login-msg', '');
      await setup();
    } catch (e) {
      setMsg('login-msg', `login failed: ${e.message}`, 'bad');
    }
  });

  /** Robot, hand and camera choice, and which immersive mode this browser offers. */
  async function setup() {
    state.phase = 'ready';
    $('setup').hidden = false;
    $('hud-box').hidden = false;
    $('hand').value = state.hand;
    let robots = [];
    try {
      robots = (await getJson('/api/live')).robots || [];
    } catch (e) {
      setMsg('xr-msg', `live view unavailable: ${e.message}`, 'warn');
    }
    const names = robots.map((r) => r.robot);
    const wanted = params.get('robot');
    if (wanted && !names.includes(wanted)) names.unshift(wanted);
    if (!names.length) names.push('r1');
    $('robot').replaceChildren(...names.map((n) => new Option(n, n)));
    $('robot').value = wanted || names[0];
    const cams = new Set();
    for (const r of robots) for (const c of r.cameras || []) cams.add(c.stream);
    for (const c of cams) $('camera').append(new Option(c, c));
    if (params.get('camera') && cams.has(params.get('camera'))) $('camera').value = params.get('camera');
    pickRobot();
    $('robot').addEventListener('change', pickRobot);
    $('hand').addEventListener('change', () => { state.hand = $('hand').value; hudDirty = true; });
    $('camera').addEventListener('change', () => setCamera($('camera').value));
    setCamera($('camera').value);

    if (!navigator.xr) {
      setMsg('xr-msg', 'WebXR is not available here (it needs HTTPS, or localhost)', 'bad');
      return;
    }
    for (const mode of ['immersive-ar', 'immersive-vr']) {
      try {
        if (await navigator.xr.isSessionSupported(mode)) { state.mode = mode; break; }
      } catch { /* try the next mode */ }
    }
    if (state.mode === 'inline') {
      setMsg('xr-msg', 'this browser offers no immersive session', 'bad');
      return;
    }
    $('enter').textContent = state.mode === 'immersive-ar' ? 'Enter XR (passthrough)' : 'Enter XR (VR)';
    $('enter').disabled = false;
    render();
  }

  function pickRobot() {
    state.robot = $('robot').value;
    hudDirty = true;
    render();
  }

  // ---- the socket ---------------------------------------------------------------------------

  function agent() {
    const ua = navigator.userAgent;
    const device = (ua.match(/Quest[^;)]*/) || [])[0];
    const browser = (ua.match(/OculusBrowser\/(\d+)/) || [])[1];
    if (device) return `${device.trim()}${browser ? ` / OculusBrowser ${browser}` : ''}`;
    return ua.slice(0, 120);
  }

  /** Opens a fresh socket (closing ours first); `takeover` replaces another headset. */
  function connect({ takeover = false } = {}) {
    if (socket) {
      const old = socket;
      socket = null;
      try { old.close(1000, 'reconnecting'); } catch { /* already closed */ }
    }
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    const ws = new WebSocket(`${proto}//${location.host}/api/xr/ws?robot=${encodeURIComponent(state.robot)}`);
    socket = ws;
    lastStatus = null; // a new session's figures start from zero
    Object.assign(state, { link: 'connecting', closeCode: null, closeReason: '', message: '', lastRefused: null });
    const mode = xr.session ? state.mode : 'inline';
    ws.onopen = () => {
      ws.send(JSON.stringify({ type: 'hello', takeover, hand: state.hand, mode, agent: agent() }));
    };
    ws.onmessage = (ev) => { if (ws === socket) onMessage(ws, ev.data); };
    ws.onclose = (ev) => {
      if (ws !== socket) return;
      state.closeCode = ev.code;
      state.closeReason = ev.reason || '';
      if (state.link !== 'busy' && state.link !== 'taken_over') state.link = 'closed';
      state.message = linkMessage();
      hudDirty = true;
      render();
    };
    hudDirty = true;
    render();
  }

  function onMessage(ws, data) {
    let msg;
    try { msg = JSON.parse(data); } catch { return; }
    switch (msg.type) {
      case 'ping':
        counters.pings++;
        ws.send(JSON.stringify({ type: 'pong', id: msg.id, t_ms: performance.now() }));
        counters.pongs++;
        return; // no re-render for a ping
      case 'welcome':
        state.link = 'open';
        state.session = msg.session;
        state.message = msg.took_over ? 'took over from the other headset' : '';
        break;
      case 'status':
        counters.statuses++;
        lastStatus = msg;
        break;
      case 'busy':
        state.link = 'busy';
        state.message = `${msg.robot} is driven by another headset (${msg.agent || '?'}, ${fmt(msg.since_s, 0)} s)`;
        break;
      case 'taken_over':
        state.link = 'taken_over';
        state.message = `another headset took over this robot${msg.by ? ` (${msg.by})` : ''}`;
        break;
      case 'refused':
        counters.refused++;
        state.lastRefused = msg;
        break;
      default:
        return;
    }
    hudDirty = true;
    render();
  }

  function linkMessage() {
    if (state.link === 'busy' || state.link === 'taken_over') return state.message;
    const why = state.closeReason ? `: ${state.closeReason}` : '';
    return `link closed (${state.closeCode}${why}) - samples stopped`;
  }

  /** One sample from this XR frame: the chosen hand's grip pose and gamepad. */
  function sample(frame) {
    const src = [...xr.session.inputSources].find((s) => s.handedness === state.hand && s.gripSpace);
    const pose = src ? frame.getPose(src.gripSpace, xr.space) : null;
    const gp = src && src.gamepad;
    const btn = (i) => (gp && gp.buttons[i]) || null;
    const axis = (i) => (gp && typeof gp.axes[i] === 'number' ? gp.axes[i] : 0);
    const p = pose ? pose.transform.position : { x: 0, y: 0, z: 0 };
    const q = pose ? pose.transform.orientation : { x: 0, y: 0, z: 0, w: 1 };
    const valid = !!pose && !pose.emulatedPosition;
    if (!valid) counters.invalidPoses++;
    // B / Y (button 5) is local: reconnect or take over while the DOM is hidden.
    const b = !!(btn(5) && btn(5).pressed);
    if (b && !bDown && state.link !== 'open' && state.link !== 'connecting') {
      connect({ takeover: state.link === 'busy' || state.link === 'taken_over' });
    }
    bDown = b;
    if (!socket || socket.readyState !== WebSocket.OPEN || state.link !== 'open') return;
    seq += 1;
    // A stalled link (Wi-Fi, the headset busy) must not queue a backlog that would arrive late
    // and all at once: this frame is skipped (the server counts the gap in seq).
    if (socket.bufferedAmount > SEND_BACKLOG_BYTES) {
      counters.held++;
      return;
    }
    socket.send(JSON.stringify({
      type: 'sample',
      seq,
      // When the pose was read, on the clock the pongs use (the frame's own time `t` is the
      // predicted display time, ahead of now).
      t_ms: performance.now(),
      p: [p.x, p.y, p.z],
      q: [q.x, q.y, q.z, q.w],
      valid,
      grip: !!(btn(1) && btn(1).pressed),
      trigger: btn(0) ? btn(0).value : 0,
      menu: !!(btn(4) && btn(4).pressed),
      stick: [axis(2), axis(3)],
      stick_pressed: !!(btn(3) && btn(3).pressed),
    }));
    counters.sent++;
  }

  // ---- the HUD ------------------------------------------------------------------------------

  const fmt = (v, d = 1) => (typeof v === 'number' && Number.isFinite(v) ? v.toFixed(d) : '-');

  /** The HUD as lines of [text, colour]. */
  function hudLines() {
    const s = lastStatus;
    const lines = [[`taco xr - ${state.robot} - ${state.hand} hand - ${xr.session ? state.mode : 'not in XR'}`, '#8a93a6']];
    const link = state.link === 'open' ? null : (state.link === 'connecting' ? 'connecting...' : state.message || 'not connected');
    if (link) {
      const hint = xr.session && state.link !== 'connecting' ? (state.link === 'closed' ? ' (B: reconnect)' : ' (B: take over)') : '';
      lines.push([`${link}${hint}`, '#ff6b6b']);
    } else if (state.message) {
      lines.push([state.message, '#f5c542']);
    }
    const t = s && s.teleop;
    if (!s) {
      lines.push(['waiting for status...', '#8a93a6']);
    } else if (!t) {
      lines.push(['teleop: not running for this robot', '#ff6b6b']);
    } else {
      const colour = { engaged: '#4fd18b', idle: '#4ea1ff', calibrating: '#f5c542', uncalibrated: '#f5c542' }[t.state] || '#d6dae3';
      lines.push([`teleop: ${String(t.state).toUpperCase()}`, colour]);
      if (t.message) lines.push([t.message, '#d6dae3']);
      if (INSTRUCTIONS[t.state]) lines.push([INSTRUCTIONS[t.state], '#8a93a6']);
      lines.push([t.recording ? `REC  ${fmt(s.episode_s)} s` : 'not recording', t.recording ? '#ff4d4d' : '#8a93a6']);
    }
    if (s) {
      const li = s.last_intervention;
      lines.push([li ? `safety: ${li.kind} ${fmt(li.age_s)} s ago` : 'safety: no intervention', li && li.age_s < 3 ? '#f5c542' : '#8a93a6']);
      const l = s.link || {};
      const refused = Object.entries(l.refused || {}).filter(([, n]) => n > 0).map(([k, n]) => `${k} ${n}`).join(', ') || 'none';
      lines.push([`link: rtt ${fmt(l.rtt_ms)} ms - ${fmt(l.sample_hz, 0)} Hz - published ${l.published ?? '-'}`, '#d6dae3']);
      lines.push([`refused: ${refused}`, refused === 'none' ? '#8a93a6' : '#f5c542']);
    }
    if (state.lastRefused) lines.push([`last refused: ${state.lastRefused.reason} ${state.lastRefused.detail || ''}`.slice(0, 90), '#8a93a6']);
    lines.push([`page: sent ${counters.sent} - ${fmt(state.fps, 0)} fps`, '#5f677a']);
    return lines;
  }

  function render() {
    const lines = hudLines();
    const hud = $('hud');
    hud.textContent = lines.map(([text]) => text).join('\n');
    hud.dataset.link = state.link;
    hud.dataset.teleop = (lastStatus && lastStatus.teleop && lastStatus.teleop.state) || '';
    $('reconnect').hidden = !(state.link === 'closed' && (counters.sent > 0 || state.closeCode !== null || xr.session));
    $('takeover').hidden = !(state.link === 'busy' || state.link === 'taken_over');
    if (state.link !== 'open' && state.message) setMsg('xr-msg', state.message, 'warn');
    else if (state.link === 'open') setMsg('xr-msg', xr.session ? 'in XR' : 'connected', 'good');
    if (hudDirty) drawHud(lines);
  }

  function drawHud(lines) {
    const c = hudCanvas.getContext('2d');
    c.clearRect(0, 0, HUD_W, HUD_H);
    c.fillStyle = 'rgba(14,16,20,0.82)';
    c.fillRect(0, 0, HUD_W, HUD_H);
    c.strokeStyle = '#4ea1ff';
    c.lineWidth = 4;
    c.strokeRect(2, 2, HUD_W - 4, HUD_H - 4);
    let y = 52;
    for (const [i, [text, colour]] of lines.entries()) {
      c.font = i === 0 ? '28px sans-serif' : (text.startsWith('teleop:') ? 'bold 44px sans-serif' : '30px sans-serif');
      c.fillStyle = colour;
      c.fillText(text, 28, y, HUD_W - 56);
      y += i === 0 ? 44 : (text.startsWith('teleop:') ? 56 : 42);
      if (y > HUD_H - 10) break;
    }
    if (xr.gl && xr.hudTex) upload(xr.hudTex, hudCanvas);
    hudDirty = false;
  }

  // ---- the live camera ----------------------------------------------------------------------

  function setCamera(stream) {
    camera.gen += 1;
    camera.stream = stream;
    $('cam').hidden = !stream;
    if (stream) cameraLoop(camera.gen);
  }

  /** Newest frame only: one request in flight, the next after the previous is decoded. */
  async function cameraLoop(gen) {
    while (gen === camera.gen) {
      const began = performance.now();
      try {
        const url = `/api/live/${encodeURIComponent(state.robot)}/camera?stream=${encodeURIComponent(camera.stream)}`;
        const r = await fetch(url, { credentials: 'same-origin', cache: 'no-store' });
        if (!r.ok) throw new Error(`HTTP ${r.status}`);
        const bitmap = await createImageBitmap(await r.blob());
        if (gen !== camera.gen) { bitmap.close(); return; }
        const el = $('cam');
        if (el.width !== bitmap.width) { el.width = bitmap.width; el.height = bitmap.height; }
        el.getContext('2d').drawImage(bitmap, 0, 0);
        el.dataset.frames = String(Number(el.dataset.frames || 0) + 1);
        if (camera.bitmap) camera.bitmap.close();
        Object.assign(camera, { bitmap, uploaded: false, aspect: bitmap.width / bitmap.height });
      } catch {
        await sleep(500); // no frame yet, or the server is away
      }
      await sleep(Math.max(0, 66 - (performance.now() - began))); // at most ~15 Hz
    }
  }

  const sleep = (ms) => new Promise((resolve) => { setTimeout(resolve, ms); });

  // ---- WebXR and WebGL ----------------------------------------------------------------------

  $('enter').addEventListener('click', enterXr);
  $('reconnect').addEventListener('click', () => connect({ takeover: false }));
  $('takeover').addEventListener('click', () => connect({ takeover: true }));

  async function enterXr() {
    if (xr.session) return;
    $('enter').disabled = true;
    state.phase = 'entering';
    try {
      const session = await navigator.xr.requestSession(state.mode, { requiredFeatures: ['local-floor'] });
      const canvas = document.createElement('canvas');
      const gl = canvas.getContext('webgl', { xrCompatible: true, alpha: true, antialias: true });
      if (!gl) throw new Error('no WebGL context');
      await gl.makeXRCompatible();
      session.updateRenderState({ baseLayer: new XRWebGLLayer(session, gl) });
      xr.space = await session.requestReferenceSpace('local-floor');
      Object.assign(xr, { session, gl });
      initGl(gl);
      session.addEventListener('end', onXrEnd);
      state.phase = 'xr';
      hudDirty = true;
      connect({ takeover: false });
      let last = 0;
      let prev = 0;
      let n = 0;
      const onFrame = (t, frame) => {
        if (xr.session !== session) return;
        session.requestAnimationFrame(onFrame);
        counters.frames++;
        if (prev) state.maxFrameGapMs = Math.max(state.maxFrameGapMs, t - prev);
        prev = t;
        if (++n >= 30) { state.fps = (n * 1000) / (t - last); last = t; n = 0; }
        if (!last) last = t;
        sample(frame);
        draw(frame);
      };
      session.requestAnimationFrame(onFrame);
    } catch (e) {
      state.phase = 'ready';
      $('enter').disabled = false;
      setMsg('xr-msg', `could not enter XR: ${e.message || e}`, 'bad');
    }
  }

  function onXrEnd() {
    xr.session = null;
    xr.gl = null;
    state.phase = 'ready';
    $('enter').disabled = false;
    // Leaving XR releases the robot: no samples, so teleop disengages either way.
    if (socket) {
      const old = socket;
      socket = null;
      old.close(1000, 'left XR');
      state.link = 'closed';
      state.closeCode = 1000;
      state.closeReason = 'left XR';
      state.message = 'left XR - link closed';
    }
    hudDirty = true;
    render();
  }

  const VS = `attribute vec2 a_pos; attribute vec2 a_uv; uniform mat4 u_mvp; varying vec2 v_uv;
    void main() { v_uv = a_uv; gl_Position = u_mvp * vec4(a_pos, 0.0, 1.0); }`;
  const FS = `precision mediump float; uniform sampler2D u_tex; varying vec2 v_uv;
    void main() { gl_FragColor = texture2D(u_tex, v_uv); }`;

  function initGl(gl) {
    const shader = (type, src) => {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    };
    const prog = gl.createProgram();
    gl.attachShader(prog, shader(gl.VERTEX_SHADER, VS));
    gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, FS));
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
    // A unit quad (x, y in [-0.5, 0.5]) with v = 0 at the top.
    const quad = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, quad);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([
      -0.5, -0.5, 0, 1, 0.5, -0.5, 1, 1, -0.5, 0.5, 0, 0, 0.5, 0.5, 1, 0,
    ]), gl.STATIC_DRAW);
    const texture = () => {
      const tex = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, tex);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
      return tex;
    };
    Object.assign(xr, {
      prog, quad, hudTex: texture(), camTex: texture(),
      loc: {
        pos: gl.getAttribLocation(prog, 'a_pos'),
        uv: gl.getAttribLocation(prog, 'a_uv'),
        mvp: gl.getUniformLocation(prog, 'u_mvp'),
        tex: gl.getUniformLocation(prog, 'u_tex'),
      },
    });
    upload(xr.hudTex, hudCanvas);
  }

  function upload(tex, source) {
    const gl = xr.gl;
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, source);
  }

  /** Column-major 4×4 product a·b. */
  function mul(a, b) {
    const o = new Float32Array(16);
    for (let c = 0; c < 4; c++) {
      for (let r = 0; r < 4; r++) {
        let s = 0;
        for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
        o[c * 4 + r] = s;
      }
    }
    return o;
  }

  /** Translation (x, y, z) and scale (w, h) as a column-major matrix. */
  const place = (x, y, z, w, h) => new Float32Array([w, 0, 0, 0, 0, h, 0, 0, 0, 0, 1, 0, x, y, z, 1]);

  function draw(frame) {
    const { gl, session } = xr;
    const layer = session.renderState.baseLayer;
    const viewer = frame.getViewerPose(xr.space);
    gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
    // Passthrough (AR) shows through a transparent clear.
    if (state.mode === 'immersive-ar') gl.clearColor(0, 0, 0, 0);
    else gl.clearColor(0.05, 0.06, 0.08, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    if (!viewer) return;
    if (hudDirty) drawHud(hudLines());
    if (camera.bitmap && !camera.uploaded) { upload(xr.camTex, camera.bitmap); camera.uploaded = true; }
    gl.useProgram(xr.prog);
    gl.bindBuffer(gl.ARRAY_BUFFER, xr.quad);
    gl.enableVertexAttribArray(xr.loc.pos);
    gl.enableVertexAttribArray(xr.loc.uv);
    gl.vertexAttribPointer(xr.loc.pos, 2, gl.FLOAT, false, 16, 0);
    gl.vertexAttribPointer(xr.loc.uv, 2, gl.FLOAT, false, 16, 8);
    gl.enable(gl.BLEND);
    gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
    gl.disable(gl.DEPTH_TEST);
    gl.activeTexture(gl.TEXTURE0);
    gl.uniform1i(xr.loc.tex, 0);
    // Head-locked: 0.6 m ahead, a little below the eyes; the camera panel to its right.
    const head = viewer.transform.matrix;
    const quads = [[xr.hudTex, place(-0.05, -0.12, -0.6, 0.48, 0.24)]];
    if (camera.stream && camera.uploaded) quads.push([xr.camTex, place(0.3, -0.12, -0.6, 0.24 * camera.aspect * 0.75, 0.18)]);
    for (const view of viewer.views) {
      const vp = layer.getViewport(view);
      gl.viewport(vp.x, vp.y, vp.width, vp.height);
      const pv = mul(view.projectionMatrix, view.transform.inverse.matrix);
      for (const [tex, model] of quads) {
        gl.bindTexture(gl.TEXTURE_2D, tex);
        gl.uniformMatrix4fv(xr.loc.mvp, false, mul(pv, mul(head, model)));
        gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
      }
    }
  }

  start();
})();
