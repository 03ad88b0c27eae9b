// mlfst live: the page. Server-sent events in (a snapshot on connect, then deltas), drawn at
// most MIN_FRAME_MS apart whatever the row rate: the plan view (Leaflet on a plane in metres,
// CRS.Simple: no tiles), the fleet list, the alerts and the followed drone's charts (uPlot).
// What was drawn is written on the DOM (data-* attributes) and on window.mlfstLive, for tests.
"use strict";
(() => {
  const COLORS = { "IDLE-HOVER": "#7f7f7f", "ASCEND": "#2ca02c", "TURN": "#ff7f0e",
                   "HMSL": "#1f77b4", "DESCEND": "#9467bd" };
  const H_COLORS = ["#1b9e77", "#d95f02", "#7570b3", "#e7298a"];
  const STALE_COLOR = "#a0a0a0";
  const MIN_FRAME_MS = 250;   // at most 4 draws a second
  const params = new URLSearchParams(location.search);
  const lag0 = params.has("lag0") ? Number(params.get("lag0")) : null;   // benchmarks only

  const S = { cfg: null, head: null, skew: 0, origin: null, drones: new Map(),
              follow: params.get("follow") || null, followRows: [], frames: 0, lag: [],
              autoFit: true, es: null, lastDraw: 0, pending: false, order: "", msgKey: "" };
  window.mlfstLive = S;
  const $ = (id) => document.getElementById(id);

  // ---- the plan view ----
  const map = L.map("plan", { crs: L.CRS.Simple, minZoom: -7, maxZoom: 8, zoomSnap: 0.25,
                              preferCanvas: true, attributionControl: false });
  map.setView([0, 0], 1);
  map.createPane("grid").style.zIndex = 350;
  const gridRenderer = L.canvas({ pane: "grid" });
  const grid = L.layerGroup().addTo(map);
  L.control.scale({ imperial: false, position: "bottomright", maxWidth: 160 }).addTo(map);
  const GridNote = L.Control.extend({
    onAdd() { this._div = L.DomUtil.create("div", "grid-note"); return this._div; },
    set(text) { if (this._div) this._div.textContent = text; } });
  const gridNote = new GridNote({ position: "bottomright" }).addTo(map);
  const FitButton = L.Control.extend({
    onAdd() {
      const b = L.DomUtil.create("button", "fit");
      b.type = "button"; b.textContent = "fit fleet"; b.title = "zoom to every drone";
      L.DomEvent.disableClickPropagation(b);
      L.DomEvent.on(b, "click", (ev) => { L.DomEvent.stop(ev); S.autoFit = true; fit(true); });
      return b;
    } });
  new FitButton({ position: "topleft" }).addTo(map);
  for (const ev of ["mousedown", "wheel", "dblclick", "touchstart"])   // the user took over
    map.getContainer().addEventListener(ev, () => { S.autoFit = false; }, { passive: true });

  function nice(x) {   // 1, 2, 5 x 10^k at or above x
    const p = Math.pow(10, Math.floor(Math.log10(x)));
    for (const m of [1, 2, 5, 10]) if (m * p >= x) return m * p;
    return 10 * p;
  }
  function drawGrid() {
    grid.clearLayers();
    const b = map.getBounds(), w = b.getEast() - b.getWest();
    if (!(w > 0)) return;
    const step = nice(w / 8), style = (v) => ({ pane: "grid", renderer: gridRenderer,
      color: v === 0 ? "#9aa0b4" : "#dfe2ea", weight: 1, interactive: false });
    for (let x = Math.floor(b.getWest() / step) * step; x <= b.getEast(); x += step)
      grid.addLayer(L.polyline([[b.getSouth(), x], [b.getNorth(), x]], style(x)));
    for (let y = Math.floor(b.getSouth() / step) * step; y <= b.getNorth(); y += step)
      grid.addLayer(L.polyline([[y, b.getWest()], [y, b.getEast()]], style(y)));
    gridNote.set(`grid ${step >= 1000 ? step / 1000 + " km" : step + " m"}` +
                 " · metres east / north of the first fix seen");
  }
  map.on("moveend zoomend resize", drawGrid);
  drawGrid();

  // local tangent plane back to latitude / longitude (WGS 84 radii at the origin): the
  // hover's geographic coordinates, to well under a metre within a few km of the origin
  function toGeo(e, n) {
    if (!S.origin) return null;
    const [lat0, lon0] = S.origin, a = 6378137.0, e2 = 6.69437999014e-3;
    const phi = lat0 * Math.PI / 180, s = Math.sin(phi), w = 1 - e2 * s * s;
    const M = a * (1 - e2) / Math.pow(w, 1.5), N = a / Math.sqrt(w);
    return [lat0 + n / M * 180 / Math.PI, lon0 + e / (N * Math.cos(phi)) * 180 / Math.PI];
  }
  map.on("mousemove", (ev) => {
    const n = ev.latlng.lat, e = ev.latlng.lng, g = toGeo(e, n);
    $("hover").textContent = `E ${e.toFixed(1)} m  N ${n.toFixed(1)} m` +
      (g ? `  ·  ${g[0].toFixed(7)}°, ${g[1].toFixed(7)}°` : "");
  });

  function layersFor(d) {
    if (d.L) return d.L;
    const nH = S.cfg.horizons_s.length, Lr = {
      track: L.polyline([], { weight: 1.5, opacity: 0.75, interactive: false }),
      link: L.polyline([], { weight: 1, dashArray: "3 3", opacity: 0.8, interactive: false }),
      regions: [], preds: [],
      ring: L.circleMarker([0, 0], { radius: 14, color: "#d7191c", weight: 3, fill: false,
                                      interactive: false }),
      pos: L.circleMarker([0, 0], { radius: 6, weight: 2, color: "#222", fillOpacity: 1 }),
    };
    for (let j = 0; j < nH; j++) {
      Lr.regions.push(L.circle([0, 0], { radius: 1, weight: 1, fillOpacity: 0.08,
                                         interactive: false }));
      Lr.preds.push(L.circleMarker([0, 0], { radius: 3, weight: 1, fillOpacity: 1,
                                             interactive: false }));
    }
    Lr.pos.bindTooltip(d.id, { direction: "top", offset: [0, -6] });
    Lr.pos.on("click", () => setFollow(d.id));
    for (const l of [Lr.track, Lr.link, ...Lr.regions, ...Lr.preds, Lr.pos]) l.addTo(map);
    d.L = Lr;
    return Lr;
  }

  function drawPlan(now) {
    let drawn = 0;
    const stride = S.drones.size > 50 ? 2 : 1;
    for (const d of S.drones.values()) {
      const r = d.rec, Lr = layersFor(d), stale = isStale(d, now), alert = isAlerting(d, now);
      const col = stale ? STALE_COLOR : COLORS[r.state] || "#333";
      const recolor = col !== d.col || alert !== d.alertDrawn;
      d.col = col;
      d.alertDrawn = alert;
      const here = [r.n, r.e];
      Lr.pos.setLatLng(here);
      if (recolor) Lr.pos.setStyle({ fillColor: col, color: alert ? "#d7191c" : "#222" });
      // a big fleet's tracks at 5 Hz: the same lines, half the points to draw
      const tr = d.track, n = tr.length, pts2 = [];
      for (let i = (n - 1) % stride; i < n; i += stride) pts2.push([tr[i][2], tr[i][1]]);
      Lr.track.setLatLngs(pts2);
      if (recolor) Lr.track.setStyle({ color: col });
      const pts = [here];
      let preds = 0, regions = 0;
      r.pred.forEach((p, j) => {
        if (j >= Lr.preds.length || p[0] === null || p[1] === null) return;
        const at = [p[1], p[0]];
        pts.push(at);
        Lr.preds[j].setLatLng(at);
        if (recolor) Lr.preds[j].setStyle({ color: col, fillColor: col });
        preds++;
        const reg = Lr.regions[j];
        if (p[2] !== null && p[2] > 0) {
          reg.setLatLng(at).setRadius(p[2]);
          if (recolor) reg.setStyle({ color: col, fillColor: col });
          if (!map.hasLayer(reg)) reg.addTo(map);
          regions++;
        } else if (map.hasLayer(reg)) reg.remove();
      });
      Lr.link.setLatLngs(pts);
      if (recolor) Lr.link.setStyle({ color: col });
      if (alert && !map.hasLayer(Lr.ring)) Lr.ring.addTo(map);
      if (!alert && map.hasLayer(Lr.ring)) Lr.ring.remove();
      if (alert) Lr.ring.setLatLng(here);
      d.drawn = { pred: preds, regions, t: r.t, stale, alert };
      drawn++;
    }
    $("plan").dataset.drones = drawn;
    const f = S.follow && S.drones.get(S.follow);
    if (f) map.panTo([f.rec.n, f.rec.e], { animate: false });
    else fit(false);
  }

  function fit(force) {
    if (!S.autoFit || !S.drones.size) return;
    const pts = [];
    for (const d of S.drones.values()) {
      pts.push([d.rec.n, d.rec.e]);
      for (const p of d.rec.pred) if (p[0] !== null) pts.push([p[1], p[0]]);
    }
    let b = L.latLngBounds(pts);
    const view = map.getBounds();
    if (!force && view.contains(b) && S.fitted) return;
    const c = b.getCenter(), half = 40;   // at least 80 m across
    b = b.extend([c.lat - half, c.lng - half]).extend([c.lat + half, c.lng + half]);
    map.fitBounds(b.pad(0.15), { animate: false });
    S.fitted = true;
  }

  // ---- the fleet list ----
  const age = (d, now) => now - d.rec.row_wall;
  const isStale = (d, now) => !(age(d, now) <= S.cfg.stale_s);
  const isAlerting = (d, now) => !!d.rec.alert && now - d.rec.alert.wall < S.cfg.alert_hold_s;
  const last = (a) => a[a.length - 1];
  function ratio(d) {   // the 3-s error over the radius given for it (or the error alone)
    const e = last(d.rec.errors), g = last(d.rec.given);
    if (e === null || e === undefined) return -1;
    return g ? e / g : e;
  }
  function attention(a, b, now) {   // alerting first, then stale, then the worst 3-s error
    return (isAlerting(b, now) - isAlerting(a, now)) || (isStale(b, now) - isStale(a, now))
      || (ratio(b) - ratio(a)) || (a.id < b.id ? -1 : a.id > b.id ? 1 : 0);
  }
  const fmt = (x, nd) => (x === null || x === undefined || !isFinite(x)) ? "–" : x.toFixed(nd);
  function fmtAge(s) {
    if (!isFinite(s)) return "–";
    return s < 60 ? `${s.toFixed(1)} s` : s < 3600 ? `${Math.floor(s / 60)} min` : `${(s / 3600).toFixed(1)} h`;
  }
  function put(el, html) {   // only what changed goes to the DOM
    if (el._html !== html) { el.innerHTML = html; el._html = html; }
  }
  function rowFor(d) {
    if (d.tr) return d.tr;
    const tr = document.createElement("tr");
    tr.dataset.drone = d.id;
    tr.innerHTML = '<td class="id"></td><td class="state"></td><td class="num spd"></td>' +
      '<td class="num hgt"></td><td class="num err"></td><td class="num age"></td><td class="al"></td>';
    tr.addEventListener("click", () => setFollow(S.follow === d.id ? null : d.id));
    d.tr = tr;
    return tr;
  }
  function drawFleet(now) {
    const list = [...S.drones.values()].sort((a, b) => attention(a, b, now));
    const body = document.querySelector("#fleet tbody");
    for (const d of list) {
      const r = d.rec, tr = rowFor(d), c = tr.children, stale = isStale(d, now);
      const alert = isAlerting(d, now), e3 = last(r.errors), g3 = last(r.given);
      put(c[0], d.id);
      put(c[1], `<span class="chip" style="background:${COLORS[r.state]}"></span>` +
        `${r.state} ${(r.p * 100).toFixed(0)} %`);
      put(c[2], fmt(r.speed, 1));
      put(c[3], fmt(r.height, 1));
      put(c[4], `<span class="${e3 !== null && g3 !== null && e3 > g3 ? "over" : ""}">` +
        `${fmt(e3, 2)}</span> / ${fmt(g3, 2)}`);
      put(c[5], fmtAge(age(d, now)) + (stale ? ' <span class="badge stale">stale</span>' : ""));
      put(c[6], (alert ? '<span class="badge alert">ALERT</span> ' : "") + (r.alerts || ""));
      const ds = { state: r.state, stale: stale ? "1" : "0", alert: alert ? "1" : "0",
        alerts: String(r.alerts), pred: String(d.drawn ? d.drawn.pred : 0),
        regions: String(d.drawn ? d.drawn.regions : 0), t: String(r.t) };
      for (const k in ds) if (tr.dataset[k] !== ds[k]) tr.dataset[k] = ds[k];
      if (tr.classList.contains("followed") !== (S.follow === d.id))
        tr.classList.toggle("followed", S.follow === d.id);
    }
    const order = list.map((d) => d.id).join("\u0000");
    if (order !== S.order) {
      for (const d of list) body.appendChild(d.tr);
      S.order = order;
    }
    $("empty").hidden = list.length > 0;
  }

  function drawAlerts(now) {
    const box = $("alerts"), on = [...S.drones.values()].filter((d) => isAlerting(d, now));
    box.hidden = !on.length;
    box.dataset.count = on.length;
    box.replaceChildren(...on.map((d) => {
      const div = document.createElement("div");
      div.dataset.drone = d.id;
      div.textContent = `⚠ ${d.id} at t = ${d.rec.alert.t.toFixed(1)} s: ${d.rec.alert.message}`;
      div.addEventListener("click", () => setFollow(d.id));
      return div;
    }));
  }

  function drawHead() {
    const h = S.head;
    if (!h) return;
    const c = h.counts, srcs = h.sources, done = srcs.filter((s) => s.done).length;
    $("counts").textContent = `${S.drones.size} drone(s) listed, ${h.drones_seen} with rows · ` +
      `${c.rows} rows · ${c.bad} bad rows skipped · ${c.alerts} alerts · ` +
      `${srcs.length} source(s)${done ? `, ${done} ended` : ""}` +
      (S.cfg && S.cfg.alert ? ` · alert: outside the ${S.cfg.level * 100} % region` : "") +
      (S.cfg && S.cfg.alert_m ? ` · alert: 1-s error over ${S.cfg.alert_m} m` : "");
    $("bad-count").textContent = c.bad;
    const msgs = h.messages, key = msgs.length + ":" + (msgs.length ? last(msgs).wall : "");
    if (key !== S.msgKey) {
      S.msgKey = key;
      $("messages").replaceChildren(...msgs.slice().reverse().map((m) => {
        const li = document.createElement("li");
        li.className = m.kind;
        li.textContent = m.text;
        return li;
      }));
    }
  }

  // ---- the followed drone ----
  let timeline = null, errors = null;
  function bands(u) {   // the top state's colour behind the probabilities, as Flight Review
    const xs = u.data[0], ctx = u.ctx, top = u.bbox.top, hgt = u.bbox.height;
    let i = 0;
    while (i < xs.length) {
      let best = 1;
      for (let s = 2; s <= 5; s++) if (u.data[s][i] > u.data[best][i]) best = s;
      let j = i + 1;
      const same = (k) => { let b = 1; for (let s = 2; s <= 5; s++) if (u.data[s][k] > u.data[b][k]) b = s; return b === best; };
      while (j < xs.length && same(j)) j++;
      const x0 = u.valToPos(xs[i], "x", true), x1 = u.valToPos(j < xs.length ? xs[j] : xs[j - 1], "x", true);
      ctx.fillStyle = COLORS[S.cfg.states[best - 1]] + "40";
      ctx.fillRect(x0, top, Math.max(1, x1 - x0), hgt);
      i = j;
    }
  }
  function charts() {
    if (timeline) return;
    const w = Math.max(300, ($("follow").clientWidth - 40) / 2), h = 170;
    timeline = new uPlot({ width: w, height: h, title: "states (background: the most likely)",
      scales: { x: { time: false }, y: { range: [0, 1] } },
      axes: [{ label: "flight time, s" }, { label: "probability" }],
      series: [{}, ...S.cfg.states.map((s) => ({ label: s, stroke: COLORS[s], width: 1.5 }))],
      legend: { live: false }, hooks: { drawClear: [bands] } }, [[], [], [], [], [], []], $("timeline"));
    const nH = S.cfg.horizons_s.length, ser = [{}];
    S.cfg.horizons_s.forEach((hs, j) => ser.push({ label: `error ${hs} s`, stroke: H_COLORS[j], width: 1.5 }));
    S.cfg.horizons_s.forEach((hs, j) => ser.push({ label: `radius ${hs} s`, stroke: H_COLORS[j], width: 1, dash: [5, 4] }));
    errors = new uPlot({ width: w, height: h, title: `error against the ${S.cfg.level * 100} % radius given for it`,
      scales: { x: { time: false } }, axes: [{ label: "flight time, s" }, { label: "m" }],
      legend: { live: false }, series: ser }, Array.from({ length: 1 + 2 * nH }, () => []), $("errors"));
  }
  function drawFollow() {
    const d = S.follow && S.drones.get(S.follow);
    $("follow").hidden = !d;
    if (!d) return;
    charts();
    const r = d.rec;
    $("follow-title").textContent = `following ${d.id}`;
    $("follow-note").textContent = `${r.state} ${(r.p * 100).toFixed(0)} % · t = ${r.t.toFixed(1)} s · ` +
      r.pred.map((p) => `${p[5]} s: radius ${fmt(p[2], 2)} m`).join(", ");
    const rows = S.followRows, nS = S.cfg.states.length, nH = S.cfg.horizons_s.length;
    const col = (k) => rows.map((x) => x[k]);
    timeline.setData([col(0), ...Array.from({ length: nS }, (_, s) => col(1 + s))]);
    errors.setData([col(0), ...Array.from({ length: 2 * nH }, (_, k) => col(1 + nS + k))]);
    $("timeline").dataset.points = rows.length;
    $("errors").dataset.points = rows.filter((x) => x[1 + nS + nH - 1] !== null).length;
  }

  function setFollow(id) {
    S.follow = id;
    S.followRows = [];
    const u = new URL(location.href);
    if (id) u.searchParams.set("follow", id); else u.searchParams.delete("follow");
    history.replaceState(null, "", u);
    connect();
    dirty();
  }
  $("unfollow").addEventListener("click", () => setFollow(null));

  // ---- drawing, at most every MIN_FRAME_MS ----
  function draw() {
    S.pending = false;
    if (!S.cfg) return;
    S.lastDraw = performance.now();
    const now = Date.now() / 1000 + S.skew;
    const fresh = [];
    if (lag0 !== null)
      for (const d of S.drones.values()) if (!d.drawn || d.drawn.t !== d.rec.t) fresh.push(d.rec.t);
    drawPlan(now);
    drawFleet(now);
    drawAlerts(now);
    drawFollow();
    drawHead();
    S.frames++;
    $("plan").dataset.frames = S.frames;
    // the drones of the first frame that drew any: the whole fleet when it came as a snapshot
    if (S.firstFleet === undefined && S.drones.size) S.firstFleet = [...S.drones.keys()].sort();
    if (fresh.length)   // after Leaflet's redraw, which it asked for in this frame
      requestAnimationFrame(() => { const w = Date.now(); for (const t of fresh) S.lag.push([t, w]); });
  }
  function dirty() {
    if (S.pending) return;
    S.pending = true;
    const wait = Math.max(0, MIN_FRAME_MS - (performance.now() - S.lastDraw));
    setTimeout(() => requestAnimationFrame(draw), wait);
  }
  setInterval(dirty, 1000);   // the ages and the stale marks move on without records

  // ---- the event stream ----
  function applyHead(h) {
    S.head = h;
    S.skew = h.now - Date.now() / 1000;
    if (h.origin) S.origin = h.origin;
  }
  function applyDrone(s) {
    let d = S.drones.get(s.id);
    if (!d) { d = { id: s.id, track: [] }; S.drones.set(s.id, d); }
    const lastT = d.track.length ? last(d.track)[0] : -Infinity;
    for (const p of s.track) if (p[0] > lastT) d.track.push(p);
    let cut = 0;
    while (cut < d.track.length && d.track[cut][0] < s.t - S.cfg.track_s) cut++;
    if (cut) d.track.splice(0, cut);
    d.rec = s;
  }
  function applyFollow(f) {
    if (!f || f.id !== S.follow) return;
    const lastT = S.followRows.length ? last(S.followRows)[0] : -Infinity;
    for (const r of f.rows) if (r[0] > lastT) S.followRows.push(r);
    const tmin = last(S.followRows) ? last(S.followRows)[0] - S.cfg.history_s : -Infinity;
    let cut = 0;
    while (cut < S.followRows.length && S.followRows[cut][0] < tmin) cut++;
    if (cut) S.followRows.splice(0, cut);
  }
  function connect() {
    if (S.es) S.es.close();
    const early = window.mlfstEarly;
    window.mlfstEarly = null;
    const es = early && early.follow === S.follow ? early.es :
      new EventSource("events" + (S.follow ? "?follow=" + encodeURIComponent(S.follow) : ""));
    if (early && es !== early.es) early.es.close();
    S.es = es;
    if (es.readyState === EventSource.OPEN) { $("conn").dataset.state = "open"; $("conn").textContent = "live"; }
    es.onopen = () => { $("conn").dataset.state = "open"; $("conn").textContent = "live"; };
    es.onerror = () => { $("conn").dataset.state = "lost"; $("conn").textContent = "connection lost, retrying"; };
    const onSnapshot = (ev) => {
      const m = JSON.parse(ev.data);
      S.cfg = m.config;
      applyHead(m);
      for (const s of m.drones) applyDrone(s);
      applyFollow(m.follow);
      legend();
      dirty();
    };
    const onDelta = (ev) => {
      if (!S.cfg) return;
      const m = JSON.parse(ev.data), f = m.fleet;
      applyHead(f);
      for (const s of f.drones) applyDrone(s);
      for (const [id, w] of Object.entries(f.row_wall)) {
        const d = S.drones.get(id);
        if (d) d.rec.row_wall = w;
      }
      applyFollow(m.follow);
      dirty();
    };
    es.addEventListener("snapshot", onSnapshot);
    es.addEventListener("delta", onDelta);
    if (early && es === early.es) {   // what came before this script ran, in order
      for (const [kind, ev] of early.queue) (kind === "snapshot" ? onSnapshot : onDelta)(ev);
      early.queue = null;
    }
  }
  function legend() {
    $("legend").replaceChildren(...S.cfg.states.map((s) => {
      const span = document.createElement("span");
      span.innerHTML = `<i style="background:${COLORS[s]}"></i>${s}`;
      return span;
    }));
  }
  connect();
})();
