// usv-base's page (docs/base-station.md): the live map, the boats, the graph, the events, the
// answers and the mission editor, from the snapshots usv-base pushes over its WebSocket.
//
// The map is plain SVG in the fleet's local frame: x east, y south on screen (SVG's y points
// down), so a point (north_m, east_m) is drawn at (east_m, -north_m). No tiles: a base station
// at sea has no tile server, and everything the fleet follows is defined in these metres.
"use strict";

(function () {
  const SVG_NS = "http://www.w3.org/2000/svg";
  const COLOURS = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
                   "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"];
  const EVENTS_SHOWN = 500;
  const $ = (id) => document.getElementById(id);

  const state = {
    snap: null,
    planFence: null,  // an imported .plan's fence, as a mission document carries it
    geometry: null,
    boats: [],
    colour: {},
    view: null, // {x, y, w, h}: the SVG viewBox in drawing units (metres)
    fitted: false,
    drag: null,
    draft: null, // {points, reference, offset_paths, fence}
    acksKey: "",
    lastEventN: 0,
  };

  // ------------------------------------------------------------------ helpers

  function el(tag, attrs, parent) {
    const node = document.createElementNS(SVG_NS, tag);
    for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
    if (parent) parent.appendChild(node);
    return node;
  }

  function clear(node) {
    while (node.firstChild) node.removeChild(node.firstChild);
  }

  function pt(p) { // [north, east] -> "x,y" in drawing units
    return `${p[1]},${-p[0]}`;
  }

  function polyline(points, attrs, parent) {
    return el("polyline", { points: points.map(pt).join(" "), ...attrs }, parent);
  }

  function fmtTime(t) {
    if (t === null || t === undefined) return "–";
    if (t > 1e8) return new Date(t * 1000).toISOString().substring(11, 21) + " UTC";
    return t.toFixed(1) + " s";
  }

  function fmt(v, digits) {
    return v === null || v === undefined ? "–" : Number(v).toFixed(digits);
  }

  function metresPerPixel() {
    const svg = $("map");
    const width = svg.clientWidth || 800;
    const height = svg.clientHeight || 600;
    return Math.max(state.view.w / width, state.view.h / height);
  }

  async function post(path, body, raw) {
    const resp = await fetch(path, {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      body: raw === undefined ? JSON.stringify(body) : raw,
    });
    let answer = {};
    try { answer = await resp.json(); } catch (e) { answer = { reason: `HTTP ${resp.status}` }; }
    return { status: resp.status, body: answer };
  }

  // ------------------------------------------------------------------ the map's viewport

  function applyView() {
    const v = state.view;
    $("map").setAttribute("viewBox", `${v.x} ${v.y} ${v.w} ${v.h}`);
    const mpp = metresPerPixel();
    const nice = [1, 2, 5];
    let bar = 1;
    for (let e = -1; e < 6; e++) {
      for (const n of nice) {
        const len = n * Math.pow(10, e);
        if (len / mpp <= 120) bar = len;
      }
    }
    $("map-scale").textContent = `${(bar / mpp).toFixed(0)} px = ${bar >= 1000 ? bar / 1000 + " km" : bar + " m"}`;
    drawDynamic();
  }

  function bounds() {
    const xs = [];
    const ys = [];
    const add = (p) => { xs.push(p[1]); ys.push(-p[0]); };
    const g = state.geometry;
    if (g) {
      (g.reference || []).forEach(add);
      Object.values(g.offset_paths || {}).forEach((line) => line.forEach(add));
      if (g.fence) {
        for (const z of g.fence.inclusions) {
          if (z.kind === "polygon") z.points.forEach(add);
          else { add([z.center[0] + z.radius_m, z.center[1] + z.radius_m]);
                 add([z.center[0] - z.radius_m, z.center[1] - z.radius_m]); }
        }
      }
    }
    if (state.snap) {
      for (const b of state.snap.boats) if (b.x_m !== null && b.x_m !== undefined) add([b.x_m, b.y_m]);
    }
    if (state.draft && state.draft.points) state.draft.points.forEach(add);
    if (!xs.length) return { x: -500, y: -500, w: 1000, h: 1000 };
    const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
    const pad = Math.max(x1 - x0, y1 - y0, 100) * 0.06;
    return { x: x0 - pad, y: y0 - pad, w: x1 - x0 + 2 * pad, h: y1 - y0 + 2 * pad };
  }

  function fit() {
    const b = bounds();
    const svg = $("map");
    const aspect = (svg.clientWidth || 800) / (svg.clientHeight || 600);
    let { x, y, w, h } = b;
    if (w / h < aspect) { const nw = h * aspect; x -= (nw - w) / 2; w = nw; }
    else { const nh = w / aspect; y -= (nh - h) / 2; h = nh; }
    state.view = { x, y, w, h };
    applyView();
  }

  function svgPoint(evt) {
    const svg = $("map");
    const p = svg.createSVGPoint();
    p.x = evt.clientX;
    p.y = evt.clientY;
    const m = svg.getScreenCTM();
    return m ? p.matrixTransform(m.inverse()) : { x: 0, y: 0 };
  }

  function installMapControls() {
    const svg = $("map");
    svg.addEventListener("wheel", (evt) => {
      evt.preventDefault();
      const p = svgPoint(evt);
      const k = Math.exp(evt.deltaY * 0.0015);
      const v = state.view;
      state.view = { x: p.x - (p.x - v.x) * k, y: p.y - (p.y - v.y) * k, w: v.w * k, h: v.h * k };
      applyView();
    }, { passive: false });
    svg.addEventListener("pointerdown", (evt) => {
      state.drag = { x: evt.clientX, y: evt.clientY, view: { ...state.view }, moved: false };
      svg.setPointerCapture(evt.pointerId);
    });
    svg.addEventListener("pointermove", (evt) => {
      const p = svgPoint(evt);
      $("map-cursor").textContent = `N ${(-p.y).toFixed(0)} m, E ${p.x.toFixed(0)} m`;
      const d = state.drag;
      if (!d) return;
      const dx = evt.clientX - d.x, dy = evt.clientY - d.y;
      if (Math.abs(dx) + Math.abs(dy) > 4) d.moved = true;
      if (!d.moved) return;
      const mpp = metresPerPixel();
      state.view = { ...d.view, x: d.view.x - dx * mpp, y: d.view.y - dy * mpp };
      applyView();
    });
    svg.addEventListener("pointerup", (evt) => {
      const d = state.drag;
      state.drag = null;
      if (d && !d.moved) {
        const p = svgPoint(evt);
        addWaypoint([-p.y, p.x]);
      }
    });
    $("map-fit").addEventListener("click", fit);
    window.addEventListener("resize", () => { if (state.view) fit(); });
  }

  // ------------------------------------------------------------------ static geometry

  function drawGeometry() {
    const g = state.geometry;
    const defs = $("map-defs");
    const fence = $("layer-fence");
    const paths = $("layer-paths");
    const pending = $("layer-pending");
    clear(defs); clear(fence); clear(paths); clear(pending);
    if (g.fence) {
      const m2 = 2 * g.fence.margin_m;
      const zone = (z, attrs, parent) => z.kind === "polygon"
        ? el("polygon", { points: z.points.map(pt).join(" "), ...attrs }, parent)
        : el("circle", { cx: z.center[1], cy: -z.center[0], r: z.radius_m, ...attrs }, parent);
      g.fence.inclusions.forEach((z, k) => {
        // The margin band inside an inclusion: a stroke 2 margins wide clipped to the zone.
        const clip = el("clipPath", { id: `inc-clip-${k}` }, defs);
        zone(z, {}, clip);
        zone(z, { class: "fence-margin", "stroke-width": m2, "clip-path": `url(#inc-clip-${k})` }, fence);
        zone(z, { class: "fence-zone inclusion" }, fence);
      });
      g.fence.exclusions.forEach((z) => {
        // Outside an exclusion: the stroke's outer half; the zone's fill covers the inner one.
        zone(z, { class: "fence-margin", "stroke-width": m2 }, fence);
        zone(z, { class: "fence-zone exclusion" }, fence);
      });
    }
    for (const [boat, line] of Object.entries(g.offset_paths || {})) {
      polyline(line, { class: "offset-path", stroke: state.colour[boat] || "#888" }, paths);
    }
    if (g.reference) polyline(g.reference, { class: "reference-path" }, paths);
    if (g.pending) {
      for (const line of Object.values(g.pending.offset_paths || {})) {
        polyline(line, { class: "pending-offset" }, pending);
      }
      if (g.pending.reference) polyline(g.pending.reference, { class: "pending-path" }, pending);
    }
  }

  function drawDraft() {
    const layer = $("layer-draft");
    clear(layer);
    const d = state.draft;
    if (!d || !state.view) return;
    const mpp = metresPerPixel();
    if (d.fence) {
      const zone = (z, cls) => z.kind === "polygon"
        ? el("polygon", { points: z.points.map(pt).join(" "), class: cls }, layer)
        : el("circle", { cx: z.center[1], cy: -z.center[0], r: z.radius_m, class: cls }, layer);
      d.fence.inclusions.forEach((z) => zone(z, "draft-fence"));
      d.fence.exclusions.forEach((z) => zone(z, "draft-fence exclusion"));
    }
    for (const line of Object.values(d.offset_paths || {})) polyline(line, { class: "draft-offset" }, layer);
    if (d.reference) polyline(d.reference, { class: "draft-path" }, layer);
    else if (d.points && d.points.length > 1) polyline(d.points, { class: "draft-path" }, layer);
    (d.points || []).forEach((p, k) => {
      const g = el("g", { transform: `translate(${p[1]} ${-p[0]}) scale(${mpp})` }, layer);
      el("circle", { r: 5, class: "draft-waypoint" }, g);
      const t = el("text", { x: 7, y: -7, class: "label" }, g);
      t.textContent = String(k + 1);
    });
  }

  // ------------------------------------------------------------------ the live part

  // Optional map tiles (usv-base --tiles URL): Web Mercator tiles placed by their corners in
  // local metres (north = (lat - lat0) R, east = (lon - lon0) R cos lat0: the plane tangent at
  // the datum, ample for a picture under the boats); none without a URL.
  const EARTH_R = 6378137.0;
  function drawTiles(snap) {
    const layer = $("layer-tiles");
    const url = snap.fleet.tiles_url;
    if (!url || !state.view) { clear(layer); return; }
    const lat0 = snap.fleet.datum.lat0_deg, lon0 = snap.fleet.datum.lon0_deg;
    const rad = Math.PI / 180;
    const v = state.view;  // SVG: x east, y = -north
    const toLat = (north) => lat0 + north / EARTH_R / rad;
    const toLon = (east) => lon0 + east / (EARTH_R * Math.cos(lat0 * rad)) / rad;
    const widthDeg = toLon(v.x + v.w) - toLon(v.x);
    const z = Math.max(0, Math.min(19, Math.round(Math.log2(360 / Math.max(widthDeg, 1e-9) * 4))));
    const n = Math.pow(2, z);
    const tileX = (lon) => Math.floor(((lon + 180) / 360) * n);
    const tileY = (lat) => Math.floor(((1 - Math.log(Math.tan(lat * rad) + 1 / Math.cos(lat * rad)) / Math.PI) / 2) * n);
    const lonOf = (x) => (x / n) * 360 - 180;
    const latOf = (y) => Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / n))) / rad;
    const north = (lat) => (lat - lat0) * rad * EARTH_R;
    const east = (lon) => (lon - lon0) * rad * EARTH_R * Math.cos(lat0 * rad);
    const x0 = tileX(toLon(v.x)), x1 = tileX(toLon(v.x + v.w));
    const y0 = tileY(toLat(-v.y)), y1 = tileY(toLat(-(v.y + v.h)));
    const key = `${url}|${z}|${x0}|${x1}|${y0}|${y1}`;
    if (layer.dataset.key === key) return;
    layer.dataset.key = key;
    clear(layer);
    if ((x1 - x0 + 1) * (y1 - y0 + 1) > 64) return;  // zoomed out too far: no tiles
    for (let tx = x0; tx <= x1; tx++) {
      for (let ty = y0; ty <= y1; ty++) {
        const left = east(lonOf(tx)), right = east(lonOf(tx + 1));
        const top = -north(latOf(ty)), bottom = -north(latOf(ty + 1));
        el("image", { href: url.replace("{z}", z).replace("{x}", tx).replace("{y}", ty),
                      x: left, y: top, width: right - left, height: bottom - top,
                      preserveAspectRatio: "none", class: "tile" }, layer);
      }
    }
  }

  function drawDynamic() {
    const snap = state.snap;
    if (!snap || !state.view) return;
    drawTiles(snap);
    const mpp = metresPerPixel();
    const tracks = $("layer-tracks");
    const boats = $("layer-boats");
    const slots = $("layer-slots");
    clear(tracks); clear(boats); clear(slots);
    for (const [boat, s] of Object.entries(snap.slots || {})) {
      if (!s.target) continue;
      const g = el("g", { transform: `translate(${s.target[1]} ${-s.target[0]}) scale(${mpp})` }, slots);
      el("circle", { r: 9, class: "slot", stroke: state.colour[boat] || "#888" }, g);
    }
    for (const b of snap.boats) {
      const colour = state.colour[b.id] || "#333";
      if (b.track && b.track.length > 1) {
        const line = b.track.slice();
        if (b.x_m !== null && b.x_m !== undefined) line.push([b.x_m, b.y_m]);
        polyline(line, { class: "track", stroke: colour }, tracks);
      }
      if (b.x_m === null || b.x_m === undefined) continue;
      const stale = b.state === "stale";
      const g = el("g", {
        class: "boat" + (stale ? " stale" : "") + (b.flags && b.flags.failsafe ? " failsafe" : ""),
        "data-boat": b.id,
        transform: `translate(${b.y_m} ${-b.x_m}) scale(${mpp})`,
      }, boats);
      // Heading: clockwise from north, as SVG's rotate() turns on a y-down screen.
      el("polygon", { points: "0,-13 7,9 0,5 -7,9", fill: colour,
                      transform: `rotate(${b.heading_deg})` }, g);
      const label = el("text", { x: 11, y: -9, class: "label" }, g);
      label.textContent = `${b.id} ${fmt(b.speed_mps, 1)} m/s`;
    }
    drawDraft();
  }

  function cell(row, k, text, title) {
    const c = row.children[k];
    if (c.textContent !== text) c.textContent = text;
    if (title !== undefined) c.title = title;
  }

  function updateTable(snap) {
    const body = $("boats").tBodies[0];
    for (const b of snap.boats) {
      let row = body.querySelector(`tr[data-boat="${b.id}"]`);
      if (!row) {
        row = document.createElement("tr");
        row.dataset.boat = b.id;
        for (let k = 0; k < 12; k++) row.appendChild(document.createElement("td"));
        row.children[0].style.color = state.colour[b.id] || "";
        body.appendChild(row);
      }
      row.dataset.ageS = b.age_s === null || b.age_s === undefined ? "" : String(b.age_s);
      row.dataset.state = b.state;
      let st = b.state;
      if (b.avoiding && b.avoiding.length) st += ` (giving way: ${b.avoiding.join(", ")})`;
      if (b.blind) st += " (blind)";
      const why = [b.supervisor ? `supervisor: ${b.supervisor}` : "", b.operator ? `operator: ${b.operator}` : ""]
        .filter(Boolean).join("; ");
      cell(row, 0, b.id);
      cell(row, 1, st, why);
      cell(row, 2, fmt(b.age_s, 2));
      cell(row, 3, b.alive === null ? "?" : b.alive ? "up" : "gone");
      cell(row, 4, fmt(b.s_m, 1));
      cell(row, 5, `${fmt(b.speed_mps, 2)} (${fmt(snap.speed_ref_mps, 2)})`);
      cell(row, 6, fmt(b.cross_track_m, 1));
      cell(row, 7, fmt(b.formation_error_m, 1));
      cell(row, 8, (b.neighbours || []).map((n) => n.live ? n.id : `(${n.id})`).join(" "),
           "in parentheses: not usable now (stale, gone, failsafe or finished)");
      const f = b.flags || {};
      cell(row, 9, [f.engaged ? "E" : "", f.failsafe ? "F" : "", f.fence_hold ? "H" : "",
                    f.fallback ? "U" : "", f.path_complete ? "C" : ""].join(""),
           "E engaged, F failsafe, H fence hold, U fallback u_c = u_d, C path complete");
      // The boat's own status (once a second): its fix and its flight controller.
      const s = b.status;
      cell(row, 10, s ? fmt(s.fix_age_s, 1) : "", s ? `status ${fmt(s.age_s, 1)} s old` : "");
      cell(row, 11, !s ? "" : !s.fc_alive ? "no FC"
        : `${s.fc_mode || "?"}${s.fc_armed === false ? " disarmed" : s.fc_armed ? " armed" : ""}`,
           s && s.reason ? `${s.state}: ${s.reason}` : "");
      row.dataset.fixAgeS = s && s.fix_age_s !== null ? String(s.fix_age_s) : "";
      row.dataset.fc = s ? String(s.fc_mode) : "";
      row.className = b.state.replace(/\s+/g, "-");
    }
    const spread = snap.along_track_spread_m;
    $("spread").textContent = spread === null ? "" : `along-track spread (max - min of s - a): ${spread.toFixed(1)} m`;
  }

  function updateGraph(snap) {
    const svg = $("graph");
    clear(svg);
    const boats = snap.fleet.boats;
    const live = new Set(snap.graph.live);
    const n = boats.length;
    const x = (k) => 20 + (n > 1 ? (280 * k) / (n - 1) : 140);
    const pos = {};
    boats.forEach((b, k) => { pos[b] = x(k); });
    const defs = el("defs", {}, svg);
    const marker = el("marker", { id: "graph-arrow", viewBox: "0 0 10 10", refX: 19, refY: 5,
                                  markerWidth: 6, markerHeight: 6, orient: "auto" }, defs);
    el("path", { d: "M 0 0 L 10 5 L 0 10 z", class: "arrow" }, marker);
    for (const e of snap.graph.edges) {
      // A directed edge a->b (b listens to a) is drawn from a to b with an arrow at b.
      const [from, to] = e.dir === `${e.b}->${e.a}` ? [e.b, e.a] : [e.a, e.b];
      const xa = pos[from], xb = pos[to];
      const far = Math.abs(boats.indexOf(e.a) - boats.indexOf(e.b)) > 1;
      const lift = far ? Math.min(Math.abs(xb - xa) / 3, 40) : 0;
      const ok = live.has(e.a) && live.has(e.b);
      const attrs = { d: `M ${xa} 60 Q ${(xa + xb) / 2} ${60 - 2 * lift} ${xb} 60`,
                      class: "edge" + (ok ? " live" : "") };
      if (e.dir !== "both") attrs["marker-end"] = "url(#graph-arrow)";
      const path = el("path", attrs, svg);
      el("title", {}, path).textContent = e.dir === "both" ? `${e.a}-${e.b}` : e.dir;
    }
    boats.forEach((b) => {
      el("circle", { cx: pos[b], cy: 60, r: 9, class: "node" + (live.has(b) ? " live" : ""),
                     stroke: state.colour[b] || "#333" }, svg);
      const t = el("text", { x: pos[b], y: 86, class: "node-label" }, svg);
      t.textContent = b;
    });
    const status = $("graph-status");
    const pieces = snap.graph.pieces.map((p) => `{${p.join(",")}}`).join(" | ");
    let text = snap.graph.split ? `split: ${pieces}` : `whole (${snap.graph.live.length} of ${n} live)`;
    if (snap.graph.reported_split.length) text += `; boats report a split: ${snap.graph.reported_split.join(", ")}`;
    status.textContent = text;
    status.dataset.split = String(snap.graph.split);
  }

  function updateEvents(snap, fresh) {
    const list = $("events");
    if (fresh) clear(list);
    for (const e of snap.events) {
      if (e.n <= state.lastEventN) continue;
      state.lastEventN = e.n;
      const li = document.createElement("li");
      li.dataset.n = e.n;
      li.dataset.boat = e.boat;
      li.className = `sev-${e.severity}`;
      li.textContent = `${fmtTime(e.t_fleet_s)} ${e.boat}: ${e.text}`;
      li.title = e.severity_name;
      list.insertBefore(li, list.firstChild);
    }
    while (list.children.length > EVENTS_SHOWN) list.removeChild(list.lastChild);
  }

  function updateAcks(snap) {
    const key = JSON.stringify(snap.acks);
    if (key === state.acksKey) return;
    state.acksKey = key;
    const box = $("acks");
    clear(box);
    for (const [name, entry] of Object.entries(snap.acks)) {
      const div = document.createElement("div");
      div.className = "ack";
      div.dataset.key = name;
      div.dataset.of = entry.of;
      div.dataset.id = entry.id;
      const h = document.createElement("h3");
      const what = entry.of === "command" ? `${entry.what} (command ${entry.id})` : `mission ${entry.id}`;
      h.textContent = entry.sent_fleet_s === null ? `${what}, not sent from here` : `${what}, sent ${fmtTime(entry.sent_fleet_s)}`;
      div.appendChild(h);
      const table = document.createElement("table");
      for (const boat of snap.fleet.boats) {
        const a = entry.answers[boat];
        const tr = document.createElement("tr");
        tr.dataset.boat = boat;
        tr.dataset.accepted = a ? String(a.accepted) : "";
        const cells = [boat, a ? (a.accepted ? "accepted" : "rejected") : "no answer",
                       a && a.delay_s !== null ? `${a.delay_s.toFixed(2)} s` : "", a ? a.reason : ""];
        for (const c of cells) {
          const td = document.createElement("td");
          td.textContent = c;
          tr.appendChild(td);
        }
        tr.className = a ? (a.accepted ? "accepted" : "rejected") : "missing";
        table.appendChild(tr);
      }
      div.appendChild(table);
      box.appendChild(div);
    }
  }

  function updateHeader(snap) {
    $("fleet-name").textContent = `fleet ${snap.fleet.id} · ${snap.fleet.boats.length} boats · base ${snap.fleet.base_id}`;
    $("fleet-time").textContent = fmtTime(snap.t_fleet_s);
    const m = snap.mission;
    let text = m.in_force ? `mission ${m.in_force.id} (${m.in_force.origin})` : "the fleet file's path";
    if (m.pending) text += ` · mission ${m.pending.id} from ${fmtTime(m.pending.valid_from)}`;
    text += ` · u_d ${fmt(snap.speed_ref_mps, 2)} m/s`;
    $("mission-status").textContent = text;
  }

  function handle(snap, fresh) {
    if (!state.boats.length || fresh) {
      state.boats = snap.fleet.boats;
      state.boats.forEach((b, k) => { state.colour[b] = COLOURS[k % COLOURS.length]; });
    }
    state.snap = snap;
    if (snap.geometry) {
      state.geometry = snap.geometry;
      drawGeometry();
    }
    if (!state.fitted && state.geometry) {
      state.fitted = true;
      fit();
    } else {
      drawDynamic();
    }
    updateHeader(snap);
    updateTable(snap);
    updateGraph(snap);
    updateEvents(snap, fresh);
    updateAcks(snap);
  }

  // ------------------------------------------------------------------ the WebSocket

  function connect() {
    const status = $("link-status");
    const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
    let fresh = true;
    ws.onopen = () => { status.textContent = "live"; status.dataset.state = "live"; };
    ws.onmessage = (msg) => {
      const snap = JSON.parse(msg.data);
      if (fresh) state.lastEventN = 0; // a new connection (or a restarted base) starts over
      handle(snap, fresh);
      fresh = false;
    };
    ws.onclose = () => {
      status.textContent = "no connection to usv-base: retrying";
      status.dataset.state = "down";
      setTimeout(connect, 1000);
    };
  }

  // ------------------------------------------------------------------ the mission editor

  function parseWaypoints() {
    const lines = $("mission-waypoints").value.split("\n");
    const points = [];
    for (let k = 0; k < lines.length; k++) {
      const line = lines[k].trim();
      if (!line || line.startsWith("#")) continue;
      const parts = line.split(/[\s,;]+/).filter(Boolean).map(Number);
      if (parts.length !== 2 || parts.some((v) => !Number.isFinite(v))) {
        return { error: `line ${k + 1}: not two numbers ("${line}")` };
      }
      points.push(parts);
    }
    return { points };
  }

  function missionBody() {
    const parsed = parseWaypoints();
    if (parsed.error) return parsed;
    const body = { frame: $("mission-frame").value, waypoints: parsed.points };
    const speed = $("mission-speed").value.trim();
    if (speed) body.speed_mps = Number(speed);
    // "s after the switch, m/s" pairs: every boat changes speed at the same fleet times.
    const schedule = $("mission-speed-schedule").value.trim();
    if (schedule) {
      const pairs = schedule.split(";").map((p) => p.split(",").map((v) => Number(v.trim())));
      if (pairs.some((p) => p.length !== 2 || p.some((v) => !Number.isFinite(v)))) {
        return { error: "schedule: 's after the switch, m/s' pairs separated by ';'" };
      }
      body.speed_schedule_after_switch = pairs;
    }
    // New slots for every boat: "boat, along m, lateral m" per line.
    const slotLines = $("mission-slots").value.split("\n").map((l) => l.trim()).filter(Boolean);
    if (slotLines.length) {
      const slots = {};
      for (const line of slotLines) {
        const [boat, along, lateral] = line.split(",").map((v) => v.trim());
        if (!boat || !Number.isFinite(Number(along)) || !Number.isFinite(Number(lateral))) {
          return { error: `slots: '${line}' is not 'boat, along m, lateral m'` };
        }
        slots[boat] = [Number(along), Number(lateral)];
      }
      body.slots = slots;
    }
    if ($("mission-use-fence").checked) {
      if (!state.planFence) return { error: "no imported fence to send: import a .plan with one" };
      body.fence = state.planFence;
    }
    const kind = $("mission-kind").value;
    if (kind) body.kind = kind;
    const radius = $("mission-turn-radius").value.trim();
    if (radius) body.turn_radius_m = Number(radius);
    return { body };
  }

  let checkTimer = null;
  let checkSeq = 0;

  function scheduleCheck() {
    clearTimeout(checkTimer);
    checkTimer = setTimeout(check, 350);
  }

  async function check() {
    const out = $("mission-check");
    const { body, error } = missionBody();
    if (error) { out.textContent = error; out.dataset.valid = "false"; return; }
    if (!body.waypoints.length) {
      out.textContent = "";
      state.draft = state.draft && state.draft.fence ? { fence: state.draft.fence } : null;
      drawDraft();
      return;
    }
    const seq = ++checkSeq;
    const { status, body: answer } = await post("/api/mission", { ...body, dry_run: true });
    if (seq !== checkSeq) return; // a newer edit is being checked
    const fence = state.draft ? state.draft.fence : null;
    if (status === 200) {
      out.textContent = `every boat would take it (switch ${state.snap ? state.snap.fleet.mission_lead_s : "?"} s after sending)`;
      out.dataset.valid = "true";
      const p = answer.preview;
      state.draft = { points: p.waypoints_local, reference: p.reference, offset_paths: p.offset_paths, fence };
    } else {
      out.textContent = answer.reason;
      out.dataset.valid = "false";
      state.draft = { points: answer.draft || [], fence };
    }
    drawDraft();
  }

  async function addWaypoint(local) {
    const frame = $("mission-frame").value;
    let line;
    if (frame === "local") {
      line = `${local[0].toFixed(1)}, ${local[1].toFixed(1)}`;
    } else {
      const { status, body } = await post("/api/convert", { frame: "local", points: [local] });
      if (status !== 200) { $("mission-check").textContent = body.reason; return; }
      const g = body.geodetic[0];
      line = `${g[0].toFixed(7)}, ${g[1].toFixed(7)}`;
    }
    const area = $("mission-waypoints");
    area.value = (area.value.trim() ? area.value.replace(/\s*$/, "\n") : "") + line;
    scheduleCheck();
  }

  async function changeFrame(evt) {
    // Keep the same points, written in the other frame.
    const { points, error } = parseWaypoints();
    const to = evt.target.value;
    const from = to === "local" ? "geodetic" : "local";
    if (error || !points.length) return;
    const { status, body } = await post("/api/convert", { frame: from, points });
    if (status !== 200) { $("mission-check").textContent = body.reason; return; }
    $("mission-waypoints").value = (to === "local"
      ? body.local.map((p) => `${p[0].toFixed(1)}, ${p[1].toFixed(1)}`)
      : body.geodetic.map((p) => `${p[0].toFixed(7)}, ${p[1].toFixed(7)}`)).join("\n");
    scheduleCheck();
  }

  async function importFile(evt) {
    const file = evt.target.files[0];
    if (!file) return;
    const text = await file.text();
    const out = $("mission-check");
    const { status, body } = await post("/api/plan", null, text);
    evt.target.value = "";
    if (status !== 200) { out.textContent = body.reason; out.dataset.valid = "false"; return; }
    $("mission-frame").value = "geodetic";
    $("mission-waypoints").value = body.waypoints.map((p) => `${p[0].toFixed(7)}, ${p[1].toFixed(7)}`).join("\n");
    if (body.speed_mps !== null) $("mission-speed").value = body.speed_mps;
    state.draft = { points: [], fence: body.fence };
    state.planFence = body.fence_document;  // the imported fence, as a mission would carry it
    if (body.notes.length) $("mission-result").textContent = body.notes.join("; ");
    await check();
  }

  async function send(evt) {
    evt.preventDefault();
    const out = $("mission-result");
    const { body, error } = missionBody();
    if (error) { out.textContent = error; out.dataset.accepted = "false"; return; }
    out.textContent = "checking…";
    out.dataset.accepted = "";
    const { status, body: answer } = await post("/api/mission", body);
    if (status === 200 && answer.accepted) {
      out.textContent = `mission ${answer.mission_id} sent: every boat switches at ${fmtTime(answer.valid_from)}`;
      out.dataset.accepted = "true";
      out.dataset.missionId = answer.mission_id;
    } else {
      out.textContent = answer.reason;
      out.dataset.accepted = "false";
    }
  }

  async function command(evt) {
    const name = evt.currentTarget.dataset.command;
    const out = $("command-result");
    if (name === "stop" && !window.confirm("Stop every boat: neutral thrust and the FC in HOLD?")) return;
    const { status, body } = await post("/api/command", { command: name });
    out.textContent = status === 200 ? `${name} sent as command ${body.command_id}` : body.reason;
    out.dataset.commandId = status === 200 ? body.command_id : "";
  }

  function installEditor() {
    $("mission-form").addEventListener("submit", send);
    $("mission-waypoints").addEventListener("input", scheduleCheck);
    for (const id of ["mission-speed", "mission-speed-schedule", "mission-kind",
                      "mission-turn-radius", "mission-slots", "mission-use-fence"]) {
      $(id).addEventListener("change", scheduleCheck);
    }
    $("mission-frame").addEventListener("change", changeFrame);
    $("mission-import").addEventListener("change", importFile);
    $("mission-clear").addEventListener("click", () => {
      $("mission-waypoints").value = "";
      $("mission-check").textContent = "";
      $("mission-result").textContent = "";
      state.draft = null;
      state.planFence = null;
      drawDraft();
    });
    for (const b of document.querySelectorAll("#commands button")) b.addEventListener("click", command);
  }

  window.addEventListener("DOMContentLoaded", () => {
    state.view = { x: -500, y: -500, w: 1000, h: 1000 };
    installMapControls();
    installEditor();
    connect();
  });
})();
