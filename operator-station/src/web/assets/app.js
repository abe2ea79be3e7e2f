// The operator's dashboard. Talks to operator-station over the WebSocket
// /ws (JSON text; message formats in operator-station/src/web/core.rs):
// draws what the session sends, and sends the keyboard's or a gamepad's
// stick, e-stop, reset and avoidance parameters. No other resources.
'use strict';

const $ = (id) => document.getElementById(id);

/** Everything the page knows. */
const S = {
  ws: null,
  connected: false,
  hello: null,
  state: null,
  lastStateAt: 0,
  updates: 0,
  scene: null,
  camera: null,
  path: [],
  echoes: [],
  history: [],
  keyStrength: 0.5,
  mapMode: 'fit',
  mapZoom: 70,
  view: null,
  dirty: true,
  /** An e-stop that went nowhere: {why, at} (performance.now() ms). */
  estopNotSent: null,
};

const HISTORY_S = 30;
const SEND_HZ = 30;
/** How long "E-STOP NOT SENT" stays up unless an e-stop is seen latched (ms). */
const NOT_SENT_SHOWN_MS = 15000;

// ---- the link to operator-station ----------------------------------------

function connect() {
  const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
  const ws = new WebSocket(`${scheme}://${location.host}/ws`);
  S.ws = ws;
  ws.onopen = () => {
    S.connected = true;
    document.body.dataset.connected = 'true';
    $('conn-text').textContent = 'connected';
    S.dirty = true;
  };
  ws.onclose = () => {
    if (S.ws !== ws) return;
    S.connected = false;
    S.ws = null;
    document.body.dataset.connected = 'false';
    $('conn-text').textContent = 'offline, retrying';
    S.dirty = true;
    setTimeout(connect, 1000);
  };
  ws.onmessage = (event) => {
    let m;
    try {
      m = JSON.parse(event.data);
    } catch (e) {
      return;
    }
    receive(m);
  };
}

function send(message) {
  if (S.ws && S.ws.readyState === WebSocket.OPEN) {
    S.ws.send(JSON.stringify(message));
    return true;
  }
  return false;
}

function receive(m) {
  switch (m.type) {
    case 'hello': onHello(m); break;
    case 'state': onState(m); break;
    case 'camera': onCamera(m); break;
    case 'scene': S.scene = m; S.dirty = true; break;
    case 'params_applied': onApplied(m); break;
    case 'refused': answer(`refused by the robot: ${m.reason}`, 'bad'); break;
    case 'error':
      if (m.code === 'estop_not_sent') estopNotSent('no robot session: it goes out once one opens', m.error);
      else answer(`not sent: ${m.error}`, 'bad');
      break;
    default: break;
  }
}

function onHello(h) {
  S.hello = h;
  S.path = [];
  S.echoes = [];
  S.history = [];
  S.camera = null;
  // The server sends this session's scene, if it has one, after the hello;
  // another robot's walls must not stay on the map.
  S.scene = null;
  document.body.classList.remove('has-camera');
  $('robot').textContent = h.robot;
  $('method').textContent = `${h.role} · session ${h.session_id}`;
  buildParams(h.methods, h.method, h.gains);
  $('params-sub').textContent = h.role === 'observer' ? 'observers cannot change them' : '';
  $('sonar-sub').textContent = `${h.sonar.count} transducers · m · rings 1 m`;
  S.dirty = true;
}

/** `a` if it is an array of `n` finite numbers, else null. */
function finite(a, n) {
  return Array.isArray(a) && a.length === n && a.every(Number.isFinite) ? a : null;
}

function onState(s) {
  // Numbers the drawing can trust: a vector with a null in it (JSON has no
  // NaN) is none, or zero.
  s.pose = finite(s.pose, 3);
  s.twist = finite(s.twist, 2);
  for (const k of ['f_b', 'tau', 'x_m']) s[k] = finite(s[k], 2) || [0, 0];
  s.ranges = Array.isArray(s.ranges) ? s.ranges : [];
  s.collision_vectors = (Array.isArray(s.collision_vectors) ? s.collision_vectors : []).filter((c) => finite(c, 2));
  S.state = s;
  S.lastStateAt = performance.now();
  S.updates += 1;
  if (s.map) {
    if (s.map.reset) {
      S.path = [];
      S.echoes = [];
    }
    for (const p of s.map.path) S.path.push(p);
    for (const p of s.map.echoes) S.echoes.push(p);
  }
  S.history.push({
    t: s.t_s,
    rtt: s.link.rtt_ms,
    up: s.link.loss_up,
    down: s.link.loss_down,
    age: s.link.command_age_ms,
    banner: s.banner,
  });
  while (S.history.length && S.history[0].t < s.t_s - HISTORY_S) S.history.shift();
  const b = document.body.dataset;
  b.updates = String(S.updates);
  b.status = s.banner;
  b.source = s.source || '';
  if (S.estopNotSent && s.banner === 'e_stop') estopSent();
  if (s.pose) {
    b.poseX = s.pose[0].toFixed(4);
    b.poseY = s.pose[1].toFixed(4);
    b.heading = s.pose[2].toFixed(4);
  }
  b.speed = s.twist ? Math.abs(s.twist[0]).toFixed(4) : '';
  b.turn = s.twist ? Math.abs(s.twist[1]).toFixed(4) : '';
  rumble(s);
  S.dirty = true;
}

function onCamera(c) {
  S.camera = c;
  $('cam').src = `data:image/${c.format};base64,${c.data}`;
  document.body.classList.add('has-camera');
  S.dirty = true;
}

function onApplied(m) {
  if (S.hello) {
    S.hello.method = m.method;
    S.hello.gains = m.gains;
    buildParams(S.hello.methods, m.method, m.gains);
  }
  const gains = m.gains.map(([n, v]) => `${n} ${fmt(v, 3)}`).join(', ');
  answer(`applied: ${m.method}; ${gains}`, 'ok');
}

function answer(text, kind) {
  const a = $('answer');
  a.textContent = text;
  a.title = text;
  a.className = kind;
}

// ---- the status banner ----------------------------------------------------

const BANNERS = {
  offline: ['NO DASHBOARD LINK', 'the page lost operator-station: reconnecting…', 'b-offline'],
  stalled: ['DASHBOARD STALLED', 'no update from operator-station for a while', 'b-offline'],
  connecting: ['CONNECTING', 'waiting for the robot…', 'b-idle'],
  ended: ['SESSION ENDED', 'the session with the robot is over', 'b-idle'],
  estop_not_sent: ['E-STOP NOT SENT', 'the robot was not stopped', 'b-estop'],
  e_stop: ['E-STOP', 'latched: the robot stays stopped until RESET (R)', 'b-estop'],
  shutting_down: ['SHUTTING DOWN', 'the robot daemon is stopping the robot', 'b-stop'],
  no_feedback: ['NO FEEDBACK', 'nothing from the robot: it brakes by its watchdog', 'b-stop'],
  base_fault: ['BASE FAULT', 'robot braked; release the deadman once it clears', 'b-stop'],
  watchdog: ['WATCHDOG', 'no valid command in time: the robot braked', 'b-warn'],
  sonar_stale: ['SONAR STALE', 'sonar too old to plan with: turn only', 'b-warn'],
  deadman_released: ['READY', 'hold ↑ / W, or A on a gamepad, to drive', 'b-ready'],
  observing: ['OBSERVING', 'another operator drives', 'b-idle'],
  driving: ['DRIVING', '', 'b-driving'],
};

function bannerKey() {
  if (S.estopNotSent) {
    if (performance.now() - S.estopNotSent.at < NOT_SENT_SHOWN_MS) return 'estop_not_sent';
    estopSent();
  }
  if (!S.connected) return 'offline';
  if (!S.state) return 'connecting';
  if (performance.now() - S.lastStateAt > 1000) return 'stalled';
  return S.state.banner;
}

function drawBanner() {
  const key = bannerKey();
  const [word, sub, cls] = BANNERS[key] || [key.toUpperCase(), '', 'b-idle'];
  const s = S.state;
  let detail = sub;
  if (key === 'driving' && s) {
    const speed = s.twist ? `${fmt(s.twist[0], 2)} m/s` : '';
    detail = `${speed} · stick from ${sourceName(s.source)}`;
  } else if (key === 'estop_not_sent') {
    detail = S.estopNotSent.why;
  } else if (key === 'no_feedback' && s && s.link.feedback_age_s != null) {
    detail = `nothing from the robot for ${fmt(s.link.feedback_age_s, 1)} s: it brakes by its watchdog`;
  }
  $('banner-word').textContent = word;
  $('banner-sub').textContent = detail;
  $('banner-sub').title = detail;
  $('banner').className = cls;
  if (!S.connected) document.body.dataset.status = 'offline';
  document.body.dataset.estopNotSent = S.estopNotSent ? 'true' : 'false';
  const chips = (s ? s.flags.join() : '') + (s ? s.bad_messages : '');
  if (chips !== S.chips) {
    S.chips = chips;
    drawFlags(s);
  }
  $('source').textContent = s ? sourceName(s.source) : '—';
  $('conn-text').textContent = S.connected
    ? `connected${s && s.clients > 1 ? ` · ${s.clients} pages` : ''}`
    : 'offline, retrying';
}

function drawFlags(s) {
  const flags = $('flags');
  flags.textContent = '';
  for (const f of s ? s.flags : []) {
    const el = document.createElement('span');
    el.className = 'flag' + (['estop', 'base_fault', 'dap_fault', 'shutting_down'].includes(f) ? ' hot'
      : ['watchdog', 'sonar_stale'].includes(f) ? ' warm' : '');
    el.textContent = f.replace('_', ' ');
    flags.appendChild(el);
  }
  if (s && s.bad_messages > 0) {
    const el = document.createElement('span');
    el.className = 'flag warm';
    el.textContent = `${s.bad_messages} page messages refused`;
    flags.appendChild(el);
  }
}

function sourceName(source) {
  if (source === 'browser') return 'dashboard';
  if (source === 'primary') return S.hello && S.hello.primary ? S.hello.primary.split(' (')[0] : '--input';
  return 'nobody';
}

// ---- canvases ---------------------------------------------------------------

/** A 2-D context sized to the canvas's CSS box at the device's pixel ratio. */
function context(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr));
  const h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
  }
  const g = canvas.getContext('2d');
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, canvas.clientWidth, canvas.clientHeight);
  return [g, canvas.clientWidth, canvas.clientHeight];
}

function css(name) {
  return getComputedStyle(document.documentElement).getPropertyValue(name).trim();
}

const C = {};
function colours() {
  for (const n of ['robot', 'path', 'obst', 'echo', 'cv', 'fb', 'tau', 'xm', 'grid', 'muted', 'text', 'up', 'down', 'ok', 'warn', 'bad']) {
    C[n] = css(`--${n}`);
  }
}

function arrow(g, x0, y0, x1, y1, colour, width, head) {
  const dx = x1 - x0, dy = y1 - y0;
  const len = Math.hypot(dx, dy);
  if (len < 1) return;
  const ux = dx / len, uy = dy / len;
  const h = Math.min(head || 9, len * 0.6);
  g.strokeStyle = colour;
  g.fillStyle = colour;
  g.lineWidth = width;
  g.beginPath();
  g.moveTo(x0, y0);
  g.lineTo(x1 - ux * h * 0.8, y1 - uy * h * 0.8);
  g.stroke();
  g.beginPath();
  g.moveTo(x1, y1);
  g.lineTo(x1 - ux * h - uy * h * 0.5, y1 - uy * h + ux * h * 0.5);
  g.lineTo(x1 - ux * h + uy * h * 0.5, y1 - uy * h - ux * h * 0.5);
  g.closePath();
  g.fill();
}

/** Robot frame (x forward, y left) to world, for a robot with heading th. */
function toWorld(pose, v) {
  const c = Math.cos(pose[2]), s = Math.sin(pose[2]);
  return [pose[0] + c * v[0] - s * v[1], pose[1] + s * v[0] + c * v[1]];
}

function robotRadius() {
  return S.hello ? Math.max(0.1, S.hello.sonar.mount_radius_m) : 0.2;
}

// ---- the map ------------------------------------------------------------------

function mapBounds() {
  const b = { x0: Infinity, y0: Infinity, x1: -Infinity, y1: -Infinity };
  const add = (x, y) => {
    if (!Number.isFinite(x) || !Number.isFinite(y)) return;
    b.x0 = Math.min(b.x0, x); b.x1 = Math.max(b.x1, x);
    b.y0 = Math.min(b.y0, y); b.y1 = Math.max(b.y1, y);
  };
  if (S.scene) {
    for (const o of S.scene.obstacles) {
      if (o.circle) {
        const [cx, cy] = o.circle.centre, r = o.circle.radius;
        add(cx - r, cy - r); add(cx + r, cy + r);
      } else if (o.polygon) {
        for (const [x, y] of o.polygon.points) add(x, y);
      }
    }
  } else if (S.echoes.length) {
    const e = echoBounds();
    add(e.x0, e.y0);
    add(e.x1, e.y1);
  }
  for (const [x, y] of S.path) add(x, y);
  const pose = S.state && S.state.pose;
  if (pose) { add(pose[0] - 1.5, pose[1] - 1.5); add(pose[0] + 1.5, pose[1] + 1.5); }
  if (!Number.isFinite(b.x0)) return { x0: -3, y0: -3, x1: 3, y1: 3 };
  return b;
}

/** Where most echo points are: a stray echo far away does not zoom the map out. */
const echoCache = { n: -1, b: null };
function echoBounds() {
  const n = S.echoes.length;
  if (echoCache.b && n >= echoCache.n && n - echoCache.n < Math.max(20, echoCache.n * 0.05)) return echoCache.b;
  const xs = S.echoes.map((p) => p[0]).sort((a, b) => a - b);
  const ys = S.echoes.map((p) => p[1]).sort((a, b) => a - b);
  const q = (a, f) => a[Math.round(f * (a.length - 1))];
  echoCache.n = n;
  echoCache.b = { x0: q(xs, 0.02), x1: q(xs, 0.98), y0: q(ys, 0.02), y1: q(ys, 0.98) };
  return echoCache.b;
}

function targetView(w, h) {
  const pose = S.state && S.state.pose;
  if (S.mapMode === 'follow' && pose) {
    return { cx: pose[0], cy: pose[1], s: S.mapZoom };
  }
  const b = mapBounds();
  const pad = 0.4;
  const bw = Math.max(2, b.x1 - b.x0 + 2 * pad), bh = Math.max(2, b.y1 - b.y0 + 2 * pad);
  return { cx: (b.x0 + b.x1) / 2, cy: (b.y0 + b.y1) / 2, s: Math.min(w / bw, h / bh) };
}

function niceStep(pxPerM) {
  for (const step of [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50]) {
    if (step * pxPerM >= 48) return step;
  }
  return 100;
}

function drawMap() {
  const [g, w, h] = context($('map'));
  g.fillStyle = '#0a0d11';
  g.fillRect(0, 0, w, h);
  const t = targetView(w, h);
  // Ease towards the target so the view does not jump as points arrive.
  if (!S.view) S.view = t;
  const v = S.view;
  const k = 0.25;
  v.cx += (t.cx - v.cx) * k;
  v.cy += (t.cy - v.cy) * k;
  v.s += (t.s - v.s) * k;
  const X = (x) => w / 2 + (x - v.cx) * v.s;
  const Y = (y) => h / 2 - (y - v.cy) * v.s;
  const still = Math.abs(t.cx - v.cx) + Math.abs(t.cy - v.cy) < 1e-3 && Math.abs(t.s - v.s) < 1e-3;
  if (!still) S.dirty = true;

  // Grid with metres.
  const step = niceStep(v.s);
  const xMin = v.cx - w / 2 / v.s, xMax = v.cx + w / 2 / v.s;
  const yMin = v.cy - h / 2 / v.s, yMax = v.cy + h / 2 / v.s;
  g.lineWidth = 1;
  g.font = '11px "DejaVu Sans Mono", monospace';
  g.fillStyle = C.muted;
  for (let x = Math.ceil(xMin / step) * step; x <= xMax; x += step) {
    const px = Math.round(X(x)) + 0.5;
    g.strokeStyle = Math.abs(x) < 1e-9 ? '#2d3a48' : C.grid;
    g.beginPath(); g.moveTo(px, 0); g.lineTo(px, h); g.stroke();
    g.fillText(`${fmt(x, step < 1 ? 1 : 0)}`, px + 3, h - 6);
  }
  for (let y = Math.ceil(yMin / step) * step; y <= yMax; y += step) {
    const py = Math.round(Y(y)) + 0.5;
    g.strokeStyle = Math.abs(y) < 1e-9 ? '#2d3a48' : C.grid;
    g.beginPath(); g.moveTo(0, py); g.lineTo(w, py); g.stroke();
    if (py > 40) g.fillText(`${fmt(y, step < 1 ? 1 : 0)}`, w - 34, py - 4);
  }
  // Scale bar.
  g.strokeStyle = C.text;
  g.lineWidth = 2;
  const sx = w - 20 - step * v.s, sy = h - 24;
  g.beginPath(); g.moveTo(sx, sy); g.lineTo(w - 20, sy); g.stroke();
  g.fillStyle = C.text;
  g.fillText(`${step} m`, sx, sy - 5);

  // Obstacles from the simulator's scene.
  if (S.scene) {
    g.fillStyle = C.obst;
    g.strokeStyle = '#6b7888';
    g.lineWidth = 1.5;
    for (const o of S.scene.obstacles) {
      g.beginPath();
      if (o.circle) {
        g.arc(X(o.circle.centre[0]), Y(o.circle.centre[1]), Math.max(1, o.circle.radius * v.s), 0, 2 * Math.PI);
      } else if (o.polygon && o.polygon.points.length > 1) {
        const pts = o.polygon.points;
        g.moveTo(X(pts[0][0]), Y(pts[0][1]));
        for (const [x, y] of pts.slice(1)) g.lineTo(X(x), Y(y));
        g.closePath();
      }
      g.fill();
      g.stroke();
    }
  }
  // Echo points the sonar heard.
  g.fillStyle = C.echo;
  g.globalAlpha = S.scene ? 0.45 : 0.8;
  const e = Math.max(2, Math.min(4, 0.04 * v.s));
  for (const [x, y] of S.echoes) g.fillRect(X(x) - e / 2, Y(y) - e / 2, e, e);
  g.globalAlpha = 1;

  // The path.
  if (S.path.length > 1) {
    g.strokeStyle = C.path;
    g.lineWidth = 2;
    g.lineJoin = 'round';
    g.beginPath();
    g.moveTo(X(S.path[0][0]), Y(S.path[0][1]));
    for (const [x, y] of S.path) g.lineTo(X(x), Y(y));
    g.stroke();
  }

  const s = S.state;
  const pose = s && s.pose;
  // The true pose, from the simulator (odometry drifts from it).
  if (S.scene && S.scene.truth) {
    const [tx, ty, th] = S.scene.truth;
    g.setLineDash([4, 3]);
    g.strokeStyle = '#9fb3c8';
    g.lineWidth = 1;
    g.beginPath();
    g.arc(X(tx), Y(ty), robotRadius() * v.s, 0, 2 * Math.PI);
    g.moveTo(X(tx), Y(ty));
    g.lineTo(X(tx + Math.cos(th) * robotRadius()), Y(ty + Math.sin(th) * robotRadius()));
    g.stroke();
    g.setLineDash([]);
  }
  if (!pose) return;
  const r = robotRadius();
  const [px, py] = [X(pose[0]), Y(pose[1])];

  // The camera's field of view.
  const fov = S.camera ? S.camera.fov_deg * Math.PI / 180 : null;
  if (fov) {
    const reach = 3.0 * v.s;
    g.fillStyle = 'rgba(79, 195, 247, 0.07)';
    g.beginPath();
    g.moveTo(px, py);
    g.arc(px, py, reach, -pose[2] - fov / 2, -pose[2] + fov / 2);
    g.closePath();
    g.fill();
  }
  // This scan's echoes as beams.
  if (S.hello && s.ranges.length) {
    const sonar = S.hello.sonar;
    const n = sonar.count;
    for (let i = 0; i < s.ranges.length && i < n; i++) {
      const range = s.ranges[i];
      if (range == null || !(range < sonar.max_range_m - 0.01) || range < sonar.min_range_m) continue;
      const b = 2 * Math.PI * i / n;
      const [ox, oy] = toWorld(pose, [Math.cos(b) * sonar.mount_radius_m, Math.sin(b) * sonar.mount_radius_m]);
      const [ex, ey] = toWorld(pose, [Math.cos(b) * (sonar.mount_radius_m + range), Math.sin(b) * (sonar.mount_radius_m + range)]);
      g.strokeStyle = rangeColour(range, 0.22);
      g.lineWidth = 1;
      g.beginPath(); g.moveTo(X(ox), Y(oy)); g.lineTo(X(ex), Y(ey)); g.stroke();
      g.fillStyle = rangeColour(range, 0.95);
      g.beginPath(); g.arc(X(ex), Y(ey), 2.5, 0, 2 * Math.PI); g.fill();
    }
  }
  // Collision vectors: from each obstacle to the robot centre.
  for (const c of s.collision_vectors) {
    const [ox, oy] = toWorld(pose, [-c[0], -c[1]]);
    arrow(g, X(ox), Y(oy), px, py, C.cv, 2.5, 9);
  }
  // The robot.
  g.fillStyle = 'rgba(79, 195, 247, 0.28)';
  g.strokeStyle = C.robot;
  g.lineWidth = 2;
  g.beginPath();
  g.arc(px, py, Math.max(5, r * v.s), 0, 2 * Math.PI);
  g.fill();
  g.stroke();
  const [hx, hy] = toWorld(pose, [r * 1.35, 0]);
  g.beginPath(); g.moveTo(px, py); g.lineTo(X(hx), Y(hy)); g.stroke();

  // V_d = K_m·X_m, the velocity asked for, and F_b, the force fed back.
  if (S.hello && s.deadman) {
    const km = S.hello.limits.max_speed_mps;
    const [vx, vy] = toWorld(pose, [s.x_m[0] * km, s.x_m[1] * km]);
    arrow(g, px, py, X(vx), Y(vy), C.xm, 3, 10);
  }
  const fb = Math.hypot(s.f_b[0], s.f_b[1]);
  if (fb > 0.05) {
    // 1 m on the map per 20 N, at most 2 m.
    const scale = Math.min(1 / 20, 2 / fb);
    const [fx, fy] = toWorld(pose, [s.f_b[0] * scale, s.f_b[1] * scale]);
    arrow(g, px, py, X(fx), Y(fy), C.fb, 3.5, 12);
  }
}

function rangeColour(range, alpha) {
  const rho = S.hello ? gain('rho_o', 0.5) : 0.5;
  if (range < rho) return `rgba(255, 91, 91, ${alpha})`;
  if (range < 2 * rho) return `rgba(255, 183, 77, ${alpha})`;
  return `rgba(106, 212, 111, ${alpha})`;
}

function gain(name, otherwise) {
  const g = S.hello && S.hello.gains.find(([n]) => n === name);
  return g ? g[1] : otherwise;
}

function drawReadout() {
  const s = S.state;
  const el = $('map-readout');
  if (!s || !s.pose) {
    el.textContent = 'no pose yet';
    return;
  }
  const [x, y, th] = s.pose;
  const deg = ((th * 180 / Math.PI) % 360 + 540) % 360 - 180;
  el.textContent = `x ${fmt(x, 2, 6)} m   y ${fmt(y, 2, 6)} m   θ ${fmt(deg, 0, 4)}°`;
}

// ---- the sonar ring -------------------------------------------------------------

function drawSonar() {
  const [g, w, h] = context($('sonar'));
  const s = S.state;
  const cx = w / 2, cy = h / 2 + 2;
  const outer = Math.min(w, h) / 2 - 20;
  const sonar = S.hello ? S.hello.sonar : { count: 16, mount_radius_m: 0.2, min_range_m: 0.15, max_range_m: 5 };
  const n = sonar.count;
  const shown = Math.min(sonar.max_range_m, 3.0);
  const rr = robotRadius();
  const R = (d) => (Math.min(d, shown + rr) / (shown + rr)) * outer;
  // Robot frame to screen: forward up, left left.
  const P = (d, b) => [cx - Math.sin(b) * R(d), cy - Math.cos(b) * R(d)];
  // Distance rings.
  g.strokeStyle = C.grid;
  g.lineWidth = 1;
  g.fillStyle = C.muted;
  g.font = '10px "DejaVu Sans Mono", monospace';
  for (let d = 1; d <= shown; d += 1) {
    g.beginPath(); g.arc(cx, cy, R(d + rr), 0, 2 * Math.PI); g.stroke();
  }
  // The influence distance ρ_o.
  const rho = gain('rho_o', null);
  if (rho) {
    g.setLineDash([3, 3]);
    g.strokeStyle = 'rgba(255, 91, 91, 0.6)';
    g.beginPath(); g.arc(cx, cy, R(rho), 0, 2 * Math.PI); g.stroke();
    g.setLineDash([]);
  }
  // One wedge per transducer, as far as its echo.
  const half = Math.PI / n * 0.86;
  const ranges = s ? s.ranges : [];
  for (let i = 0; i < n; i++) {
    const b = 2 * Math.PI * i / n;
    const range = ranges[i];
    const heard = range != null && range < sonar.max_range_m - 0.01 && range >= sonar.min_range_m;
    const d = heard ? sonar.mount_radius_m + range : shown + rr;
    g.fillStyle = heard ? rangeColour(range, 0.55) : 'rgba(120, 135, 155, 0.10)';
    g.beginPath();
    g.moveTo(cx, cy);
    // Canvas angles are clockwise from +x; bearing b is CCW from "up".
    const a = -Math.PI / 2 - b;
    g.arc(cx, cy, R(d), a - half, a + half);
    g.closePath();
    g.fill();
    // The range, in metres, outside the ring.
    const [lx, ly] = [cx - Math.sin(b) * (outer + 11), cy - Math.cos(b) * (outer + 11)];
    g.fillStyle = heard ? (range < (rho || 0.5) ? '#ff8a8a' : C.text) : C.muted;
    g.textAlign = 'center';
    g.textBaseline = 'middle';
    g.fillText(heard ? fmt(range, range < 10 ? 2 : 1) : '—', lx, ly);
  }
  g.textAlign = 'start';
  g.textBaseline = 'alphabetic';
  // The robot and its heading.
  g.fillStyle = 'rgba(79, 195, 247, 0.35)';
  g.strokeStyle = C.robot;
  g.lineWidth = 2;
  g.beginPath(); g.arc(cx, cy, R(rr), 0, 2 * Math.PI); g.fill(); g.stroke();
  g.beginPath(); g.moveTo(cx, cy); g.lineTo(cx, cy - R(rr) - 8); g.stroke();
  // Collision vectors, robot frame: from each obstacle to the centre.
  for (const c of s ? s.collision_vectors : []) {
    const d = Math.hypot(c[0], c[1]);
    const b = Math.atan2(-c[1], -c[0]);
    const [ox, oy] = P(d, b);
    arrow(g, ox, oy, cx, cy, C.cv, 2, 7);
  }
}

// ---- X_m, F_b and τ_b --------------------------------------------------------------

function drawForce() {
  const [g, w, h] = context($('force'));
  const s = S.state;
  const cx = w / 2, cy = h / 2;
  const R = Math.min(w, h) / 2 - 12;
  const xMax = S.hello ? S.hello.x_max : 1;
  const kb = S.hello ? S.hello.k_b : 0.05;
  const sat = s && s.saturated;
  // Stick frame: forward up, left left; the ring is x_max (and full stick).
  const P = (v, scale) => [cx - v[1] * scale, cy - v[0] * scale];
  g.strokeStyle = C.grid;
  g.lineWidth = 1;
  g.beginPath(); g.moveTo(cx - R, cy); g.lineTo(cx + R, cy); g.moveTo(cx, cy - R); g.lineTo(cx, cy + R); g.stroke();
  g.strokeRect(cx - R, cy - R, 2 * R, 2 * R);
  g.strokeStyle = sat ? C.bad : '#3b4757';
  g.lineWidth = sat ? 4 : 1.5;
  g.beginPath(); g.arc(cx, cy, R, 0, 2 * Math.PI); g.stroke();
  if (!s) return;
  const unit = R / xMax;
  // K_b·F_b before saturation: beyond the ring when saturated.
  const raw = [s.f_b[0] * kb, s.f_b[1] * kb];
  if (Math.hypot(raw[0], raw[1]) * unit > 2) {
    const far = Math.min(Math.hypot(raw[0], raw[1]) * unit, R * 1.6) / (Math.hypot(raw[0], raw[1]) * unit);
    const [fx, fy] = P([raw[0] * far, raw[1] * far], unit);
    g.setLineDash([4, 3]);
    arrow(g, cx, cy, fx, fy, C.fb, 2, 8);
    g.setLineDash([]);
  }
  // τ_b, what the stick's motors push with.
  const [tx, ty] = P(s.tau, unit);
  g.globalAlpha = 0.35 + 0.65 * s.fade;
  arrow(g, cx, cy, tx, ty, C.tau, 4, 11);
  g.globalAlpha = 1;
  // X_m, where the stick is.
  const [sx, sy] = P(s.x_m, R);
  g.strokeStyle = C.xm;
  g.lineWidth = 2;
  g.beginPath(); g.moveTo(cx, cy); g.lineTo(sx, sy); g.stroke();
  g.fillStyle = s.deadman ? C.xm : '#2c3a2e';
  g.beginPath(); g.arc(sx, sy, 7, 0, 2 * Math.PI); g.fill(); g.stroke();
  if (sat) {
    g.fillStyle = C.bad;
    g.font = 'bold 15px "DejaVu Sans", sans-serif';
    g.fillText('SAT', w - 36, 16);
  }
  g.fillStyle = C.muted;
  g.font = '10px "DejaVu Sans", sans-serif';
  g.fillText('fwd', cx + 4, 10);
}

function drawForceReadout() {
  const s = S.state;
  if (!s) return;
  $('v-xm').textContent = `${fmt(s.x_m[0], 2, 5)} ${fmt(s.x_m[1], 2, 5)}${s.deadman ? '' : ' (off)'}`;
  $('v-fb').textContent = `${fmt(Math.hypot(s.f_b[0], s.f_b[1]), 1)} N`;
  const tau = $('v-tau');
  tau.textContent = `${fmt(Math.hypot(s.tau[0], s.tau[1]), 2)}${s.saturated ? ' SAT' : ''}`;
  tau.style.color = s.saturated ? C.bad : '';
  tau.style.fontWeight = s.saturated ? '700' : '';
  $('v-fade').textContent = fmt(s.fade, 2);
  $('v-twist').textContent = s.twist ? `${fmt(s.twist[0], 2)} ${fmt(s.twist[1], 2)}` : '—';
}

// ---- the camera ---------------------------------------------------------------

function drawCameraAge() {
  const s = S.state;
  const el = $('cam-age');
  if (!S.camera || !s || s.camera_age_s == null) {
    el.textContent = S.camera ? 'camera age unknown' : 'no picture';
    el.className = 'muted';
    return;
  }
  const age = s.camera_age_s;
  el.textContent = `camera ${fmt(age, 1)} s old · ${S.camera.width}×${S.camera.height}, ${fmt(S.camera.fov_deg, 0)}°`;
  el.className = age > 1.5 ? 'stale' : age > 0.6 ? 'old' : 'muted';
}

// ---- link health ------------------------------------------------------------------

const STATUS_COLOURS = {
  driving: '#2e9d4a', deadman_released: '#3c4a5c', observing: '#3c4a5c', connecting: '#333b46', ended: '#333b46',
  watchdog: '#e08a1e', sonar_stale: '#e08a1e', e_stop: '#d63a3a', no_feedback: '#9c2a7a',
  base_fault: '#d63a3a', shutting_down: '#d63a3a',
};

function spark(canvas, series, colours, floor) {
  const [g, w, h] = context(canvas);
  const hist = S.history;
  if (!hist.length) return null;
  const t1 = hist[hist.length - 1].t, t0 = t1 - HISTORY_S;
  let max = floor;
  for (const p of hist) for (const f of series) { const v = f(p); if (v != null && v > max) max = v; }
  const X = (t) => ((t - t0) / HISTORY_S) * w;
  const Y = (v) => h - 2 - (v / max) * (h - 5);
  series.forEach((f, i) => {
    g.strokeStyle = colours[i];
    g.lineWidth = 1.5;
    g.beginPath();
    let pen = false;
    for (const p of hist) {
      const v = f(p);
      if (v == null || !Number.isFinite(v)) { pen = false; continue; }
      if (pen) g.lineTo(X(p.t), Y(v)); else g.moveTo(X(p.t), Y(v));
      pen = true;
    }
    g.stroke();
  });
  g.fillStyle = C.muted;
  g.font = '9px "DejaVu Sans Mono", monospace';
  g.fillText(fmt(max, max < 10 ? 1 : 0), 2, 9);
  return max;
}

function drawLink() {
  const s = S.state;
  spark($('s-rtt'), [(p) => p.rtt], [C.up], 5);
  spark($('s-loss'), [(p) => p.up * 100, (p) => p.down * 100], [C.up, C.down], 1);
  spark($('s-age'), [(p) => p.age], [C.echo], 20);
  const [g, w, h] = context($('s-status'));
  const hist = S.history;
  if (hist.length) {
    const t1 = hist[hist.length - 1].t, t0 = t1 - HISTORY_S;
    for (let i = 0; i < hist.length; i++) {
      const a = hist[i], b = hist[i + 1];
      const x0 = ((a.t - t0) / HISTORY_S) * w;
      const x1 = b ? ((b.t - t0) / HISTORY_S) * w : w;
      g.fillStyle = STATUS_COLOURS[a.banner] || '#333b46';
      g.fillRect(x0, 0, Math.max(1, x1 - x0 + 0.5), h);
    }
  }
  if (!s) return;
  $('v-rtt').textContent = s.link.rtt_ms != null ? `${fmt(s.link.rtt_ms, 1)} ms` : '—';
  $('v-loss').textContent = `${fmt(s.link.loss_up * 100, 1)} / ${fmt(s.link.loss_down * 100, 1)} %`;
  $('v-age').textContent = s.link.command_age_ms != null ? `${fmt(s.link.command_age_ms, 0)} ms` : '—';
  $('v-status').textContent = (BANNERS[s.banner] || [s.banner])[0].toLowerCase();
}

// ---- avoidance parameters ------------------------------------------------------

const GAIN_HELP = {
  k_r: 'K_r, spring to the reference (N/m)',
  d_r: 'D_r, damper to the reference (N·s/m)',
  k_o: 'K_o, obstacle spring (N/m)',
  d_o: 'D_o, obstacle damper (N·s/m)',
  m_s: 'M_s, virtual mass (kg)',
  rho_o: 'ρ_o, influence distance (m)',
  rho_speed_s: 'growth of ρ_o with speed (s)',
  rate_filter_s: 'distance-rate filter (s)',
};

function buildParams(methods, method, gains) {
  const select = $('method-select');
  select.textContent = '';
  for (const m of methods) {
    const o = document.createElement('option');
    o.value = m;
    o.textContent = m;
    o.selected = m === method;
    select.appendChild(o);
  }
  const box = $('gains');
  box.textContent = '';
  for (const [name, value] of gains) {
    const label = document.createElement('label');
    label.title = GAIN_HELP[name] || name;
    label.textContent = name;
    const input = document.createElement('input');
    input.type = 'number';
    input.step = 'any';
    // Four figures on screen; only what the operator changes is sent.
    const shown = String(Number(value.toPrecision(4)));
    input.value = shown;
    input.dataset.gain = name;
    input.dataset.current = shown;
    input.addEventListener('input', () => {
      input.classList.toggle('changed', Number(input.value) !== Number(input.dataset.current));
    });
    label.appendChild(input);
    box.appendChild(label);
  }
  const controller = !S.hello || S.hello.role !== 'observer';
  select.disabled = !controller;
  $('apply').disabled = !controller;
}

function submitParams(event) {
  event.preventDefault();
  if (!S.hello) return;
  const message = { type: 'params', gains: [] };
  const method = $('method-select').value;
  if (method && method !== S.hello.method) message.method = method;
  for (const input of $('gains').querySelectorAll('input')) {
    const v = Number(input.value);
    if (input.value.trim() === '' || !Number.isFinite(v)) {
      answer(`${input.dataset.gain}: "${input.value}" is not a number`, 'bad');
      return;
    }
    if (v !== Number(input.dataset.current)) message.gains.push([input.dataset.gain, v]);
  }
  if (!message.method && !message.gains.length) {
    answer('nothing changed', '');
    return;
  }
  if (send(message)) answer('sent, waiting for the robot…', '');
  // Back to the keyboard for driving.
  document.activeElement.blur();
}

// ---- driving: keyboard and gamepad ---------------------------------------------------

const DRIVE_KEYS = {
  ArrowUp: [1, 0], KeyW: [1, 0],
  ArrowDown: [-1, 0], KeyS: [-1, 0],
  ArrowLeft: [0, 1], KeyA: [0, 1],
  ArrowRight: [0, -1], KeyD: [0, -1],
};
const held = new Set();
/** What this page last sent: a held stick is repeated, a release sent once. */
let sentHeld = false;
let pad = { estop: false, reset: false };

function inField(event) {
  const t = event.target;
  return t && (t.tagName === 'INPUT' || t.tagName === 'SELECT' || t.tagName === 'TEXTAREA');
}

function keyStick() {
  let x = 0, y = 0;
  for (const code of held) {
    x += DRIVE_KEYS[code][0];
    y += DRIVE_KEYS[code][1];
  }
  const k = S.keyStrength;
  return { x: clamp(x, -1, 1) * k, y: clamp(y, -1, 1) * k };
}

function estop() {
  if (send({ type: 'estop' })) {
    // operator-station answers `estop_not_sent` if no session is open.
    estopSent();
  } else {
    estopNotSent('no link to operator-station: nothing was sent');
  }
  const b = $('estop');
  b.blur();
}

/** An e-stop went nowhere (or only waits for a session): say so, biggest. */
function estopNotSent(why, full) {
  S.estopNotSent = { why, at: performance.now() };
  answer(full || `E-STOP NOT SENT: ${why}`, 'bad');
  S.dirty = true;
}

function estopSent() {
  S.estopNotSent = null;
  S.dirty = true;
}

function resetEstop() {
  send({ type: 'reset_estop' });
  $('reset').blur();
}

document.addEventListener('keydown', (e) => {
  if (e.code === 'Space') {
    // The e-stop works wherever the focus is.
    e.preventDefault();
    if (!e.repeat) estop();
    return;
  }
  if (inField(e) || e.ctrlKey || e.metaKey || e.altKey) return;
  if (DRIVE_KEYS[e.code]) {
    e.preventDefault();
    held.add(e.code);
    tickInput();
    return;
  }
  if (e.repeat) return;
  if (e.code === 'KeyR') resetEstop();
  else if (e.code === 'KeyF') toggleMapMode();
  else if (e.key === '+' || e.key === '=') setStrength(S.keyStrength + 0.1);
  else if (e.key === '-' || e.key === '_') setStrength(S.keyStrength - 0.1);
});

document.addEventListener('keyup', (e) => {
  if (DRIVE_KEYS[e.code]) {
    held.delete(e.code);
    tickInput();
  }
});

// A page that loses focus never hears its keys come up: let go of them.
function releaseAll() {
  held.clear();
  tickInput();
}
window.addEventListener('blur', releaseAll);
document.addEventListener('visibilitychange', () => { if (document.hidden) releaseAll(); });

function setStrength(k) {
  S.keyStrength = Math.round(clamp(k, 0.1, 1) * 10) / 10;
  $('kbd-speed').textContent = `stick ${Math.round(S.keyStrength * 100)} %`;
}

function gamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const p of pads) if (p && p.connected) return p;
  return null;
}

/**
 * The operator is looking at this page. A gamepad is read by every tab
 * whatever has the focus, and background tabs still tick (about once a
 * second): only the page in front may drive with it.
 */
function inFront() {
  return document.visibilityState === 'visible' && document.hasFocus();
}

/** Reads the keys and the gamepad; sends the stick (30 Hz while held, once on release). */
function tickInput() {
  let stick = null;
  if (held.size) {
    stick = { ...keyStick(), deadman: true };
  }
  const p = gamepad();
  if (p) {
    const dead = (v) => (Math.abs(v) < 0.12 ? 0 : v);
    const a = p.buttons[0] && p.buttons[0].pressed;
    if (!stick && a && inFront()) {
      stick = { x: clamp(-dead(p.axes[1] || 0), -1, 1), y: clamp(-dead(p.axes[0] || 0), -1, 1), deadman: true };
    }
    // B e-stops from any tab, in front or not: stopping is always safe.
    const b = !!(p.buttons[1] && p.buttons[1].pressed);
    if (b && !pad.estop) estop();
    pad.estop = b;
  }
  if (stick) {
    send({ type: 'stick', x: stick.x, y: stick.y, deadman: true });
    sentHeld = true;
  } else if (sentHeld) {
    if (send({ type: 'stick', x: 0, y: 0, deadman: false })) sentHeld = false;
  }
}
setInterval(tickInput, 1000 / SEND_HZ);

/** A gamepad's rumble as a cue of |τ_b| (best effort: not every pad or browser has one). */
let lastRumble = 0;
function rumble(s) {
  const p = gamepad();
  if (!p || !p.vibrationActuator || !S.hello) return;
  const now = performance.now();
  if (now - lastRumble < 100) return;
  const level = clamp(Math.hypot(s.tau[0], s.tau[1]) / (S.hello.x_max || 1), 0, 1);
  if (level < 0.03) return;
  lastRumble = now;
  try {
    p.vibrationActuator.playEffect('dual-rumble', {
      startDelay: 0,
      duration: 120,
      weakMagnitude: level,
      strongMagnitude: level * level,
    }).catch(() => {});
  } catch (e) {
    // No rumble here.
  }
}

// ---- map mode -------------------------------------------------------------------

function toggleMapMode() {
  S.mapMode = S.mapMode === 'fit' ? 'follow' : 'fit';
  if (S.mapMode === 'follow' && S.view) S.mapZoom = S.view.s;
  $('map-mode').textContent = S.mapMode;
  S.dirty = true;
}

$('map').addEventListener('wheel', (e) => {
  e.preventDefault();
  if (S.mapMode !== 'follow') toggleMapMode();
  S.mapZoom = clamp(S.mapZoom * (e.deltaY < 0 ? 1.15 : 1 / 1.15), 8, 600);
  S.dirty = true;
}, { passive: false });

// ---- helpers and the frame loop -----------------------------------------------

function clamp(v, lo, hi) {
  return Math.min(hi, Math.max(lo, v));
}

/** A number with `digits` decimals, padded to `width`; '—' for none. */
function fmt(v, digits, width) {
  if (v == null || !Number.isFinite(v)) return '—';
  const text = v.toFixed(digits);
  return width ? text.padStart(width) : text;
}

function frame() {
  drawBanner();
  if (S.dirty) {
    S.dirty = false;
    drawMap();
    drawReadout();
    drawSonar();
    drawForce();
    drawForceReadout();
    drawCameraAge();
    drawLink();
  }
  requestAnimationFrame(frame);
}

$('estop').addEventListener('click', estop);
$('reset').addEventListener('click', resetEstop);
$('map-mode').addEventListener('click', toggleMapMode);
$('params').addEventListener('submit', submitParams);
window.addEventListener('resize', () => { S.dirty = true; });
colours();
setStrength(S.keyStrength);
connect();
requestAnimationFrame(frame);
