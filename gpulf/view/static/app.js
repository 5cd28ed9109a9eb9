// gpulf view: the page's controls, its requests to the local server, click-to-focus.
//
// Every control change asks for a new render at once; a render still in flight is aborted
// (and the server drops a waiting one), so dragging a slider shows the newest setting as
// fast as the device renders, never a queue of old ones. The server does the work: this
// script only reads controls, draws answers and converts slopes to depths for display.
"use strict";

const $ = (id) => document.getElementById(id);
const SLOPE_FAMILIES = new Set(["hyperfan", "dualfan", "plane"]);

let info = null;          // /api/info
let inflight = null;      // AbortController of the render in flight
let renderSeq = 0;        // number of the newest render request
let filteredURL = null;   // object URL of the image shown (the PNG download)
let inputSeq = 0;
let marks = [];           // clicked points [{v, u, second}]
// this page's name for the server, which supersedes only a page's own older requests
const CLIENT = Math.random().toString(36).slice(2) + Date.now().toString(36);

// --- small helpers -------------------------------------------------------------------------

async function getJSON(url) {
  const r = await fetch(url);
  const body = await r.json();
  if (!r.ok) throw new Error(body.error || r.statusText);
  return body;
}

async function answerError(r) {
  try { return (await r.json()).error || r.statusText; } catch (e) { return r.statusText; }
}

function showError(message) {
  const box = $("error");
  box.textContent = message || "";
  box.hidden = !message;
}

function setStatus(text, busy) {
  $("status").textContent = text;
  document.body.classList.toggle("busy", !!busy);
}

function fmt(x, digits = 3) {
  return Number.isFinite(x) ? String(Number(x.toFixed(digits))) : String(x);
}

function seconds(s) {
  return s >= 1 ? `${s.toFixed(2)} s` : `${(1000 * s).toFixed(s < 0.01 ? 1 : 0)} ms`;
}

function method() {
  return document.querySelector("input[name=method]:checked").value;
}

// --- geometry: slope <-> depth (gpulf.geometry: m = scale (1/focus_depth - 1/z)) -----------

function depthOf(m) {
  const g = info.geometry;
  const inv = g.inv0 - m / g.scale;
  if (inv < -1e-15 * Math.max(g.inv0, 1e-300)) return NaN;  // beyond infinity
  return inv > 0 ? 1 / inv : Infinity;
}

function slopeOf(z) {
  const g = info.geometry;
  return g.scale * (g.inv0 - 1 / z);
}

function depthText(m) {
  const z = depthOf(m);
  if (Number.isNaN(z)) return "beyond \u221e";
  return z === Infinity ? "\u221e" : `${z.toPrecision(4)} m`;
}

// --- the settings the page sends --------------------------------------------------------

function query() {
  const p = new URLSearchParams();
  const family = $("family").value;
  p.set("family", family);
  p.set("slope1", $("slope1").value);
  p.set("slope2", $("slope2").value);
  p.set("bw", $("bw").value);
  if (family === "hyperfan" && $("hypercone_bw").value !== "") p.set("hypercone_bw", $("hypercone_bw").value);
  p.set("hypercone_method", $("hypercone_method").value);
  p.set("rolloff", $("rolloff").value);
  if ($("rolloff").value === "butter") p.set("order", $("order").value);
  p.set("keep", $("keep").value);
  p.set("method", method());
  const [backend, device] = $("backend").value.split(":");
  p.set("backend", backend);
  p.set("device", device);
  p.set("t", $("t").value);
  p.set("s", $("s").value);
  return p.toString();
}

// --- rendering -----------------------------------------------------------------------------

function loadImage(img, url) {
  return new Promise((resolve, reject) => {
    img.onload = () => resolve();
    img.onerror = () => reject(new Error("the server sent an image the browser cannot show"));
    img.src = url;
  });
}

function describe(m) {
  const parts = [m.passband, `view (${m.view.join(", ")})`];
  if (m.method === "spatial") {
    const pct = (100 * m.taps / m.of);
    parts.push(`spatial on ${m.backend} (${m.device})`,
               `${m.taps.toLocaleString("en")} of ${m.of.toLocaleString("en")} taps (${pct < 1 ? pct.toPrecision(2) : pct.toFixed(1)} %)`,
               `render ${seconds(m.render_s)}`);
    if (m.design_s > 0) parts.push(`taps designed in ${seconds(m.design_s)}`);
    if (m.prepare_s > 0) parts.push(`light field moved to the device in ${seconds(m.prepare_s)}`);
  } else {
    parts.push(`exact by 2D FFTs (${m.device})`, `render ${seconds(m.render_s)}`);
    if (m.prepare_s > 0) parts.push(`light field prepared in ${seconds(m.prepare_s)}`);
  }
  return parts.join(" \u00b7 ");
}

async function render() {
  const q = query();
  if (inflight) inflight.abort();
  const ctrl = new AbortController();
  inflight = ctrl;
  const seq = ++renderSeq;
  setStatus("rendering\u2026", true);
  updateCommands(q);
  try {
    const r = await fetch(`/api/render.png?${q}&client=${CLIENT}&seq=${seq}`, { signal: ctrl.signal });
    if (r.status === 409) return;  // superseded by a newer request of this page
    if (!r.ok) throw new Error(await answerError(r));
    const meta = JSON.parse(r.headers.get("X-Gpulf-Info"));
    const blob = await r.blob();
    if (seq !== renderSeq) return;
    const url = URL.createObjectURL(blob);
    await loadImage($("filtered"), url);
    if (filteredURL) URL.revokeObjectURL(filteredURL);
    filteredURL = url;
    const a = $("download-png");
    a.href = url;
    a.download = `gpulf-view-t${meta.view[0]}-s${meta.view[1]}.png`;
    a.removeAttribute("aria-disabled");
    $("filtered-caption").textContent = `(${meta.method}, ${meta.method === "spatial" ? meta.backend : "FFT"})`;
    $("render-info").textContent = describe(meta);
    $("filtered").dataset.query = q;  // which settings the image shows (the tests read it)
    $("filtered").dataset.info = JSON.stringify(meta);
    showError(null);
  } catch (e) {
    if (e.name === "AbortError") return;
    if (seq === renderSeq) showError(e.message);
  } finally {
    if (seq === renderSeq) {
      inflight = null;
      setStatus(`ready \u00b7 render ${seq}`, false);
    }
  }
}

async function loadInput() {
  const t = $("t").value, s = $("s").value;
  const seq = ++inputSeq;
  try {
    const r = await fetch(`/api/input.png?t=${t}&s=${s}`);
    if (!r.ok) throw new Error(await answerError(r));
    const blob = await r.blob();
    if (seq !== inputSeq) return;
    const img = $("input");
    const old = img.src;
    await loadImage(img, URL.createObjectURL(blob));
    if (old.startsWith("blob:")) URL.revokeObjectURL(old);
    $("input-caption").textContent = `(view ${t}, ${s})`;
    img.dataset.view = `${t},${s}`;
  } catch (e) {
    showError(e.message);
  }
}

async function updateCommands(q) {
  $("download-cmd").href = "/api/settings.sh?" + q;
  try {
    const c = await getJSON("/api/commands?" + q);
    $("command").textContent = c.current;
  } catch (e) {
    $("command").textContent = "";
  }
}

// --- controls ------------------------------------------------------------------------------

function drawSlopes() {
  const lim = parseFloat($("slope-limit").value);
  const a = parseFloat($("slope1").value), b = parseFloat($("slope2").value);
  for (const [id, v] of [["slope1-range", a], ["slope2-range", b]]) {
    const r = $(id);
    r.min = -lim; r.max = lim; r.value = v;
  }
  const frac = (x) => Math.min(1, Math.max(0, (x + lim) / (2 * lim)));
  const fill = document.querySelector("#slope-slider .fill");
  fill.style.left = `${100 * frac(a)}%`;
  fill.style.width = `${100 * (frac(b) - frac(a))}%`;
  if (info && info.geometry) {
    $("near").value = Number.isFinite(depthOf(a)) ? Number(depthOf(a).toPrecision(6)) : "";
    $("far").value = Number.isFinite(depthOf(b)) ? Number(depthOf(b).toPrecision(6)) : "";
    $("depth-note").textContent = `${depthText(a)} to ${depthText(b)}`;
  }
}

function setSlopes(a, b) {
  const lo = Math.min(a, b), hi = Math.max(a, b);
  $("slope1").value = fmt(lo, 4);
  $("slope2").value = fmt(hi, 4);
  const need = Math.max(Math.abs(lo), Math.abs(hi));
  if (need > parseFloat($("slope-limit").value)) $("slope-limit").value = Math.ceil(need + 0.5);
  drawSlopes();
}

function onSlopeSlider(ev) {
  let a = parseFloat($("slope1-range").value), b = parseFloat($("slope2-range").value);
  if (a > b) {  // a handle cannot pass the other
    if (ev.target.id === "slope1-range") a = b; else b = a;
  }
  $("slope1").value = fmt(a, 2);
  $("slope2").value = fmt(b, 2);
  drawSlopes();
  render();
}

function onSlopeNumber() {
  const a = parseFloat($("slope1").value), b = parseFloat($("slope2").value);
  if (Number.isFinite(a) && Number.isFinite(b)) setSlopes(a, b);
  render();
}

function onDepth(ev) {
  const z = parseFloat(ev.target.value);
  if (!(z > 0)) { showError(`${ev.target.id} depth must be a positive number of metres`); return; }
  const m = slopeOf(z);
  if (ev.target.id === "near") setSlopes(m, parseFloat($("slope2").value));
  else setSlopes(parseFloat($("slope1").value), m);
  render();
}

function linkLog(rangeId, numberId, digits) {
  $(rangeId).addEventListener("input", () => {
    $(numberId).value = Number(Math.pow(10, parseFloat($(rangeId).value)).toPrecision(digits));
    render();
  });
  $(numberId).addEventListener("change", () => {
    const v = parseFloat($(numberId).value);
    if (v > 0) $(rangeId).value = Math.log10(v);
    render();
  });
}

function linkView(axis) {
  const onChange = (src, dst) => () => {
    $(dst).value = $(src).value;
    marks = [];
    drawMarks();
    loadInput();
    render();
  };
  $(`${axis}-range`).addEventListener("input", onChange(`${axis}-range`, axis));
  $(axis).addEventListener("change", onChange(axis, `${axis}-range`));
}

function showFamilyRows() {
  const f = $("family").value;
  document.querySelector(".slopes").hidden = !SLOPE_FAMILIES.has(f);
  $("hcbw-row").hidden = f !== "hyperfan";
  $("hcmethod-row").hidden = !(f === "hyperfan" || f === "hypercone");
  $("order").hidden = $("rolloff").value !== "butter";
  const spatial = method() === "spatial";
  $("keep").disabled = $("keep-range").disabled = $("backend").disabled = !spatial;
}

// --- click-to-focus ------------------------------------------------------------------------

function drawMarks() {
  for (const img of [$("input"), $("filtered")]) {
    const box = img.parentElement.querySelector(".marks");
    box.replaceChildren();
    if (!img.naturalWidth) continue;
    for (const m of marks) {
      const d = document.createElement("div");
      d.className = "mark" + (m.second ? " second" : "");
      d.style.left = `${100 * (m.u + 0.5) / img.naturalWidth}%`;
      d.style.top = `${100 * (m.v + 0.5) / img.naturalHeight}%`;
      box.appendChild(d);
    }
  }
}

async function onImageClick(ev) {
  const img = ev.currentTarget;
  if (!img.naturalWidth) return;
  const rect = img.getBoundingClientRect();
  const clampTo = (x, n) => Math.min(n - 1, Math.max(0, x));
  const u = clampTo(Math.floor((ev.clientX - rect.left) * img.naturalWidth / rect.width), img.naturalWidth);
  const v = clampTo(Math.floor((ev.clientY - rect.top) * img.naturalHeight / rect.height), img.naturalHeight);
  const widen = ev.shiftKey && marks.length > 0;
  const t = $("t").value, s = $("s").value;
  $("focus-info").textContent = `estimating the slope at (${v}, ${u})\u2026`;
  try {
    const limit = Math.max(4, parseFloat($("slope-limit").value) || 0);  // look at least as far as the slider
    const res = await getJSON(`/api/focus?t=${t}&s=${s}&v=${v}&u=${u}&limit=${limit}`);
    const w = Math.max(0, parseFloat($("focus-width").value) || 0);
    if (widen) {
      setSlopes(Math.min(parseFloat($("slope1").value), res.slope - w),
                Math.max(parseFloat($("slope2").value), res.slope + w));
      marks.push({ v, u, second: true });
    } else {
      setSlopes(res.slope - w, res.slope + w);
      marks = [{ v, u, second: false }];
    }
    drawMarks();
    let text = `(${v}, ${u}): slope ${fmt(res.slope)} px/view`;
    if (info.geometry) text += `, ${depthText(res.slope)}`;
    text += res.contrast < 0.2 ? " (little texture here: a guess)" : "";
    const fi = $("focus-info");
    fi.textContent = text;
    fi.dataset.slope = res.slope;
    fi.dataset.point = `${v},${u}`;
    showError(null);
    render();
  } catch (e) {
    $("focus-info").textContent = "";
    showError(e.message);
  }
}

// --- start ---------------------------------------------------------------------------------

async function start() {
  try {
    info = await getJSON("/api/info");
  } catch (e) {
    showError(`cannot read the light field's description: ${e.message}`);
    return;
  }
  const [nt, ns, nv, nu, nc] = info.shape;
  $("source").textContent = `${info.source}: ${nt} x ${ns} views of ${nv} x ${nu} pixels, ${nc} channel${nc > 1 ? "s" : ""}`
    + (info.weighted ? ", weighted" : "");
  const [lo, hi] = info.slope_range;
  $("slope-limit").value = Math.max(2, Math.ceil(Math.max(Math.abs(lo), Math.abs(hi)) + 0.5));
  setSlopes(lo, hi);
  $("bw").value = 0.035; $("bw-range").value = Math.log10(0.035);
  $("keep").value = info.keep; $("keep-range").value = Math.log10(info.keep);
  const sel = $("backend");
  for (const d of info.devices) {
    const o = document.createElement("option");
    o.value = `${d.backend}:${d.device}`;
    o.textContent = `${d.backend}: ${d.label}`;
    o.selected = d.backend === info.backend && d.device === info.device;
    sel.appendChild(o);
  }
  for (const [axis, n, c] of [["t", nt, info.centre[0]], ["s", ns, info.centre[1]]]) {
    $(`${axis}-range`).max = n - 1; $(axis).max = n - 1;
    $(`${axis}-range`).value = c; $(axis).value = c;
  }
  if (info.geometry) $("depth-row").hidden = false;
  $("download-png").setAttribute("aria-disabled", "true");

  for (const id of ["slope1-range", "slope2-range"]) $(id).addEventListener("input", onSlopeSlider);
  for (const id of ["slope1", "slope2"]) $(id).addEventListener("change", onSlopeNumber);
  $("slope-limit").addEventListener("change", drawSlopes);
  for (const id of ["near", "far"]) $(id).addEventListener("change", onDepth);
  linkLog("bw-range", "bw", 3);
  linkLog("keep-range", "keep", 3);
  linkView("t");
  linkView("s");
  for (const id of ["family", "hypercone_method", "rolloff", "backend"]) {
    $(id).addEventListener("change", () => { showFamilyRows(); render(); });
  }
  for (const id of ["hypercone_bw", "order"]) $(id).addEventListener("change", render);
  for (const r of document.querySelectorAll("input[name=method]")) {
    r.addEventListener("change", () => { showFamilyRows(); render(); });
  }
  for (const id of ["input", "filtered"]) {
    $(id).addEventListener("click", onImageClick);
    $(id).addEventListener("load", drawMarks);
  }
  showFamilyRows();
  loadInput();
  render();
}

start();
