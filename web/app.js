// facet bench page: plain JavaScript, no build step. Every API call sends
// the bearer token when one is needed (kept in sessionStorage, never in a
// cookie); the live view and the events are read with fetch() streams so
// that they carry the same header.
'use strict';

const $ = (id) => document.getElementById(id);
let token = sessionStorage.getItem('facet-token') || '';
let lights = [];
let lightOn = null;
let measuring = false;
let liveAbort = null;
let tokenWaiters = [];

function headers(extra) {
  const h = Object.assign({}, extra || {});
  if (token) h.Authorization = 'Bearer ' + token;
  return h;
}

// Resolves once the user has typed a token (after a 401).
function askToken() {
  return new Promise((resolve) => {
    tokenWaiters.push(resolve);
    const d = $('token-dialog');
    if (!d.open) d.showModal();
  });
}

$('token-form').addEventListener('submit', () => {
  token = $('token-input').value.trim();
  sessionStorage.setItem('facet-token', token);
  const w = tokenWaiters;
  tokenWaiters = [];
  w.forEach((f) => f());
});

async function api(path, opts) {
  opts = opts || {};
  for (;;) {
    const r = await fetch(path, Object.assign({}, opts, {
      headers: headers(opts.body ? { 'Content-Type': 'application/json' } : {}),
      cache: 'no-store',
    }));
    if (r.status !== 401) return r;
    await askToken();
  }
}

async function apiJson(path, opts) {
  const r = await api(path, opts);
  let body = null;
  try { body = await r.json(); } catch (e) { body = { ok: false, error: 'not JSON (' + r.status + ')' }; }
  return { status: r.status, body };
}

function message(text, error) {
  $('message').textContent = text || '';
  $('message').className = error ? 'error' : '';
}

// --- status and lights -------------------------------------------------------

function showState(st) {
  const b = $('state');
  b.textContent = st.state;
  b.className = 'badge ' + st.state;
  $('drivers').textContent = st.drivers || (st.fault ? 'fault: ' + st.fault : '');
  measuring = st.state === 'measuring' || st.state === 'fitting';
  $('measure').disabled = measuring || st.state !== 'idle';
  $('abort').disabled = !measuring;
  if ('lights' in st) { lightOn = st.lights; markLeds(); }
  if (st.measurement) showProgress(st.measurement);
  else if (!measuring) $('progress-text').textContent = '';
  $('live-paused').hidden = !measuring;
}

function markLeds() {
  for (const b of $('leds').children)
    b.classList.toggle('on', (b.dataset.light === 'off' && lightOn === null) || b.dataset.light === lightOn);
}

async function loadLights() {
  const { body } = await apiJson('/api/v1/lights');
  if (!body.ok) return;
  lights = body.available || [];
  lightOn = body.lights;
  const box = $('leds');
  box.textContent = '';
  for (const name of lights.concat(['off'])) {
    const b = document.createElement('button');
    b.type = 'button';
    b.textContent = name;
    b.dataset.light = name;
    b.id = 'led-' + name;
    b.addEventListener('click', () => setLight(name));
    box.appendChild(b);
  }
  markLeds();
}

async function setLight(name) {
  const { status, body } = await apiJson('/api/v1/lights', { method: 'POST', body: JSON.stringify({ light: name }) });
  if (!body.ok) return message(body.error + ' (' + status + ')', true);
  lightOn = body.lights;
  markLeds();
}

// --- live view -----------------------------------------------------------------

function indexOf(buf, pat, from) {
  outer: for (let i = from || 0; i <= buf.length - pat.length; i++) {
    for (let j = 0; j < pat.length; j++) if (buf[i + j] !== pat[j]) continue outer;
    return i;
  }
  return -1;
}

function concat(a, b) {
  const c = new Uint8Array(a.length + b.length);
  c.set(a, 0);
  c.set(b, a.length);
  return c;
}

const CRLF2 = new TextEncoder().encode('\r\n\r\n');

function showFrame(jpeg, head) {
  const url = URL.createObjectURL(new Blob([jpeg], { type: 'image/jpeg' }));
  const img = $('live');
  const old = img.dataset.url;
  img.onload = () => { if (old) URL.revokeObjectURL(old); };
  img.dataset.url = url;
  img.src = url;
  const frame = /X-Facet-Frame: *(\d+)/i.exec(head);
  const state = /X-Facet-State: *(\w+)/i.exec(head);
  if (frame) { $('frame-no').textContent = frame[1]; img.dataset.frame = frame[1]; }
  if (state) { img.dataset.state = state[1]; $('live-paused').hidden = state[1] !== 'paused'; }
}

// multipart/x-mixed-replace parts: headers, blank line, Content-Length bytes.
async function runLive() {
  if (liveAbort) liveAbort.abort();
  const ctl = new AbortController();
  liveAbort = ctl;
  const overlay = $('overlay').checked ? 'saturation' : 'none';
  try {
    const r = await api('/api/v1/live.mjpg?overlay=' + overlay, { signal: ctl.signal });
    if (!r.ok) {
      const b = await r.json().catch(() => ({}));
      $('live-paused').hidden = false;
      $('live-paused').textContent = 'No live view: ' + (b.error || r.status);
      return;
    }
    const reader = r.body.getReader();
    let buf = new Uint8Array(0);
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buf = concat(buf, value);
      for (;;) {
        const end = indexOf(buf, CRLF2, 0);
        if (end < 0) break;
        const head = new TextDecoder().decode(buf.subarray(0, end));
        const m = /Content-Length: *(\d+)/i.exec(head);
        if (!m) { buf = buf.subarray(end + 4); continue; }
        const len = parseInt(m[1], 10);
        if (buf.length < end + 4 + len) break;
        showFrame(buf.slice(end + 4, end + 4 + len), head);
        buf = buf.slice(end + 4 + len);
      }
    }
  } catch (e) {
    if (ctl.signal.aborted) return;
  }
  if (liveAbort === ctl) setTimeout(runLive, 2000);
}

$('overlay').addEventListener('change', runLive);

function drawHistogram(h) {
  const c = $('histogram'), g = c.getContext('2d');
  const bins = h.bins || [];
  g.clearRect(0, 0, c.width, c.height);
  const max = Math.max(1, ...bins);
  const w = c.width / Math.max(1, bins.length);
  g.fillStyle = '#455a64';
  bins.forEach((v, i) => {
    const y = Math.log1p(v) / Math.log1p(max) * (c.height - 2);
    g.fillRect(i * w, c.height - y, Math.max(1, w - 1), y);
  });
  g.fillStyle = '#c62828';
  g.fillRect(c.width - 2, 0, 2, c.height);
}

function showLive(l) {
  $('focus').textContent = l.focus.toFixed(1);
  $('saturated').textContent = (100 * l.saturated_fraction).toFixed(2) + ' %';
  drawHistogram(l.histogram);
}

// --- measure -------------------------------------------------------------------

function showProgress(p) {
  $('progress').value = p.progress || 0;
  $('progress-text').textContent = (p.sample || '') + ': ' + (p.stage || '') + ' ' + (p.done || 0) + '/' + (p.total || 0) +
    ' (' + Math.round(100 * (p.progress || 0)) + ' %)';
}

$('measure-form').addEventListener('submit', async (ev) => {
  ev.preventDefault();
  const sample = $('sample').value.trim();
  const { status, body } = await apiJson('/api/v1/measure', { method: 'POST', body: JSON.stringify({ sample }) });
  if (status !== 202) return message(body.error + ' (' + status + ')', true);
  message('measurement ' + body.id + ' started');
  $('progress').value = 0;
});

$('abort').addEventListener('click', async () => {
  const { body } = await apiJson('/api/v1/abort', { method: 'POST' });
  message(body.aborted ? 'aborting…' : 'nothing to abort');
});

// --- results and history ---------------------------------------------------------

async function blobUrl(path) {
  const r = await api(path);
  if (!r.ok) return null;
  return URL.createObjectURL(await r.blob());
}

function fmt(v, d) { return typeof v === 'number' ? v.toFixed(d) : '–'; }

async function showResult(id) {
  if (!id) return;
  const { status, body } = await apiJson('/api/v1/measurements/' + encodeURIComponent(id));
  if (status !== 200) return;
  const s = (body.stats || {}).sigma_alpha_deg || {};
  const rows = [
    ['id', id], ['sample', body.sample_id], ['finished', body.finished],
    ['σ median', fmt(s.median, 3) + ' °'], ['σ mean', fmt(s.mean, 3) + ' °'],
    ['σ p05 – p95', fmt(s.p05, 3) + ' – ' + fmt(s.p95, 3) + ' °'],
    ['fitted', (body.counts || {}).fitted + ' of ' + (body.counts || {}).pixels + ' pixels'],
  ];
  const t = $('result-stats');
  t.textContent = '';
  for (const [k, v] of rows) {
    const tr = t.insertRow();
    tr.insertCell().textContent = k;
    tr.insertCell().textContent = v;
  }
  const ul = $('result-warnings');
  ul.textContent = '';
  for (const w of body.warnings || []) {
    const li = document.createElement('li');
    li.textContent = typeof w === 'string' ? w : (w.message || JSON.stringify(w));
    ul.appendChild(li);
  }
  const url = await blobUrl('/api/v1/measurements/' + encodeURIComponent(id) + '/preview.png');
  const img = $('result-map');
  if (img.src.startsWith('blob:')) URL.revokeObjectURL(img.src);
  if (url) img.src = url;
  img.dataset.id = id;
  $('result').hidden = false;
  $('result-empty').hidden = true;
}

function drawTrend(rows) {
  const c = $('trend'), g = c.getContext('2d');
  g.clearRect(0, 0, c.width, c.height);
  const pts = rows.filter((r) => typeof r.sigma_alpha_deg_median === 'number' && r.finished)
    .map((r) => ({ t: Date.parse(r.finished), v: r.sigma_alpha_deg_median })).sort((a, b) => a.t - b.t);
  g.fillStyle = '#6b7380';
  g.font = '12px sans-serif';
  if (!pts.length) { g.fillText('no results for this sample', 10, 20); return; }
  const t0 = pts[0].t, t1 = Math.max(pts[pts.length - 1].t, t0 + 1);
  let lo = Math.min(...pts.map((p) => p.v)), hi = Math.max(...pts.map((p) => p.v));
  if (hi - lo < 1e-6) { lo -= 0.5; hi += 0.5; }
  const X = (t) => 50 + (t - t0) / (t1 - t0) * (c.width - 70);
  const Y = (v) => c.height - 25 - (v - lo) / (hi - lo) * (c.height - 45);
  g.fillText(hi.toFixed(2) + '°', 2, Y(hi) + 4);
  g.fillText(lo.toFixed(2) + '°', 2, Y(lo) + 4);
  g.fillText('σ median over time', 50, c.height - 6);
  g.strokeStyle = '#1565c0';
  g.beginPath();
  pts.forEach((p, i) => (i ? g.lineTo(X(p.t), Y(p.v)) : g.moveTo(X(p.t), Y(p.v))));
  g.stroke();
  g.fillStyle = '#1565c0';
  for (const p of pts) g.fillRect(X(p.t) - 3, Y(p.v) - 3, 6, 6);
  c.dataset.points = pts.length;
}

async function loadHistory() {
  const sample = $('history-sample').value;
  const q = sample ? '?limit=200&sample=' + encodeURIComponent(sample) : '?limit=200';
  const { body } = await apiJson('/api/v1/measurements' + q);
  if (!body.ok) return;
  const rows = body.measurements;
  const tb = $('history').tBodies[0];
  tb.textContent = '';
  for (const r of rows) {
    const tr = tb.insertRow();
    tr.dataset.id = r.id;
    tr.insertCell().textContent = r.finished || '';
    tr.insertCell().textContent = r.sample || '';
    tr.insertCell().textContent = fmt(r.sigma_alpha_deg_median, 3);
    tr.insertCell().textContent = r.fitted == null ? '' : r.fitted;
    tr.insertCell().textContent = r.state === 'done' ? 'done' : r.state + (r.error ? ': ' + r.error : '');
    if (r.state === 'done') tr.addEventListener('click', () => showResult(r.id));
  }
  if (!sample) {
    const sel = $('history-sample');
    const known = new Set([...sel.options].map((o) => o.value));
    for (const s of new Set(rows.map((r) => r.sample).filter(Boolean)))
      if (!known.has(s)) sel.add(new Option(s, s));
  }
  drawTrend(sample ? rows : rows.filter((r) => r.sample === (rows[0] || {}).sample));
  return rows;
}

$('history-sample').addEventListener('change', loadHistory);

// --- events ------------------------------------------------------------------------

function onEvent(name, data) {
  let d;
  try { d = JSON.parse(data); } catch (e) { return; }
  if (name === 'state') showState(d);
  else if (name === 'progress') showProgress(d);
  else if (name === 'live') showLive(d);
  else if (name === 'result') {
    message(d.ok ? 'measurement ' + d.id + ' done' : 'measurement ' + d.id + ': ' + d.error, !d.ok);
    if (d.ok) { $('progress').value = 1; showResult(String(d.id)); }
    loadHistory();
  }
}

async function runEvents() {
  try {
    const r = await api('/api/v1/events');
    const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
    let buf = '';
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buf += value;
      let k;
      while ((k = buf.indexOf('\n\n')) >= 0) {
        const block = buf.slice(0, k);
        buf = buf.slice(k + 2);
        let name = 'message', data = '';
        for (const line of block.split('\n')) {
          if (line.startsWith('event: ')) name = line.slice(7);
          else if (line.startsWith('data: ')) data += line.slice(6);
        }
        if (data) onEvent(name, data);
      }
    }
  } catch (e) { /* reconnect below */ }
  $('state').textContent = 'reconnecting…';
  setTimeout(runEvents, 2000);
}

async function start() {
  const { body } = await apiJson('/api/v1/status');
  if (body.ok) showState(body);
  await loadLights();
  const rows = await loadHistory();
  const done = (rows || []).find((r) => r.state === 'done');
  if (done) showResult(done.id);
  runEvents();
  runLive();
}

start();
