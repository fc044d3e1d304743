// The set-up page: place each marker's first-frame position in every view (paper section 3.2,
// step 1), edit the view polygons, pick the rigid head set and the rulers, save a session file
// through facecap's own session loader. The draft's format is label/setup_app.py's docstring.
"use strict";

const VIEW_COLOURS = {front: "#4aa3ff", mirror_left: "#f5b73b", mirror_right: "#c77dff"};
const VERTEX_PICK_PX = 9;     // screen distance at which a polygon corner is grabbed
const MARKER_PICK_PX = 6;     // ... at which a placed marker is grabbed (drag) or selected (click)
const SYNC_DELAY_MS = 150;
const LOW_DOT_SCORE = 0.3;    // dots scoring less are mostly silhouette fragments (dots.py)    // edits are sent to the server this long after the last one

const S = {
  info: null, draft: null, revision: 0, dots: null, proposals: [], cursor: {marker: 0, view: "front"},
  mode: "markers", undo: [], redo: [], pending: 0, stale: false, lastSnap: null, error: null,
  syncTimer: 0, syncing: null, dirty: false, hover: null,
};
let viewer;

// --------------------------------------------------------------------------- draft helpers
const markers = () => S.draft.markers;
const viewNames = () => S.info.views.filter((v) => S.draft.views[v]);
function mstate(m, v) {
  if (m.initial[v]) return m.manual && m.manual.includes(v) ? "manual" : "placed";
  if (m.invisible.includes(v)) return "invisible";
  if (S.proposals.some((p) => p.marker === m.name && p.view === v)) return "proposed";
  return "missing";
}
function missingCount() {
  let n = 0;
  for (const m of markers()) for (const v of viewNames()) if (!m.initial[v] && !m.invisible.includes(v)) n++;
  return n;
}
function insidePolygon(poly, x, y) {
  let inside = false;
  for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
    const [xi, yi] = poly[i], [xj, yj] = poly[j];
    if ((yi > y) !== (yj > y) && x < ((xj - xi) * (y - yi)) / (yj - yi) + xi) inside = !inside;
  }
  return inside;
}
function viewAt(x, y) {
  // the current view first (polygons may overlap at their borders)
  const order = [S.cursor.view, ...viewNames().filter((v) => v !== S.cursor.view)];
  return order.find((v) => S.draft.views[v] && insidePolygon(S.draft.views[v], x, y)) || null;
}

/** Record an undoable edit: fn(draft) changes it; the server gets it shortly after. */
const snapshot = () => JSON.stringify({draft: S.draft, cursor: S.cursor});
function restore(text) { const o = JSON.parse(text); S.draft = o.draft; S.cursor = o.cursor; }
function edit(fn) {
  S.undo.push(snapshot());
  if (S.undo.length > 500) S.undo.shift();
  S.redo = [];
  fn(S.draft);
  changed();
}
function changed() {
  S.dirty = true;
  S.unsaved = true;
  clearTimeout(S.syncTimer);
  S.syncTimer = setTimeout(sync, SYNC_DELAY_MS);
  render();
}
function undo() {
  if (!S.undo.length) return FC.status("nothing to undo", "warn");
  S.redo.push(snapshot());
  restore(S.undo.pop());
  changed();
  FC.status("undone");
}
function redo() {
  if (!S.redo.length) return FC.status("nothing to redo", "warn");
  S.undo.push(snapshot());
  restore(S.redo.pop());
  changed();
  FC.status("redone");
}

/** Send the draft to the server (one request at a time; the newest draft wins). */
async function sync() {
  if (S.syncing) { await S.syncing; }
  if (!S.dirty || S.stale) return;
  S.dirty = false;
  const body = {revision: S.revision, draft: S.draft};
  S.syncing = FC.api("PUT", "/api/draft", body).then((r) => {
    S.revision = r.revision;
    if (S.polygonsChanged && S.mode !== "polygons") { S.polygonsChanged = false; loadDots(); }
  }).catch((e) => {
    if (e.status === 409) { S.stale = true; FC.status(e.message, "error"); showSaveError(e.message); }
    else FC.status(`not saved to the server: ${e.message}`, "error");
  }).finally(() => { S.syncing = null; });
  await S.syncing;
}
async function flush() {
  clearTimeout(S.syncTimer);
  while (S.pending > 0) await new Promise((r) => setTimeout(r, 20));
  await sync();
}

// ----------------------------------------------------------------------------- the cursor
function order() {
  const out = [];
  for (const v of viewNames()) for (let i = 0; i < markers().length; i++) out.push([i, v]);
  return out;
}
/** Move the cursor to the next (marker, view) still missing after the current one. */
function advance() {
  const o = order();
  const k = o.findIndex(([i, v]) => i === S.cursor.marker && v === S.cursor.view);
  for (let s = 1; s <= o.length; s++) {
    const [i, v] = o[(k + s) % o.length];
    const m = markers()[i];
    if (!m.initial[v] && !m.invisible.includes(v)) { S.cursor = {marker: i, view: v}; return; }
  }
}
function setCursor(i, v) {
  S.cursor = {marker: (i + markers().length) % markers().length, view: v || S.cursor.view};
  render();
  const row = document.getElementById(`m-${S.cursor.marker}`);
  if (row) row.scrollIntoView({block: "nearest"});
}
function skipView() {
  const vs = viewNames();
  S.cursor.view = vs[(vs.indexOf(S.cursor.view) + 1) % vs.length];
  render();
}
function markInvisible() {
  const {marker, view} = S.cursor;
  edit((d) => {
    const m = d.markers[marker];
    delete m.initial[view];
    if (!m.invisible.includes(view)) m.invisible.push(view);
  });
  advance();
  render();
}
function unplace() {
  const {marker, view} = S.cursor;
  edit((d) => {
    const m = d.markers[marker];
    delete m.initial[view];
    m.invisible = m.invisible.filter((v) => v !== view);
  });
}

// ------------------------------------------------------------------------- placing markers
/** Place the current marker at a click (the view is the polygon it falls in), then ask the
 *  tracker's snap for the dot centre. The cursor advances at once, so fast clicks queue. */
function place(x, y) {
  const view = viewAt(x, y);
  if (!view) return FC.status("that point lies outside every view polygon", "warn");
  const i = S.cursor.marker;
  if (view !== S.cursor.view) S.cursor.view = view;
  const name = markers()[i].name;
  edit((d) => {
    const m = d.markers[i];
    m.initial[view] = [x, y];
    m.invisible = m.invisible.filter((v) => v !== view);
    if (m.manual) m.manual = m.manual.filter((v) => v !== view);
  });
  advance();
  S.pending++;
  render();
  FC.api("POST", "/api/snap", {points: [{marker: name, uv: [x, y], view}]}).then((r) => {
    const p = r.points[0];
    const m = S.draft.markers[i];
    if (m && m.name === name && m.initial[view] && m.initial[view][0] === x && m.initial[view][1] === y) {
      m.initial[view] = p.uv;
      S.lastSnap = {from: [x, y], to: p.uv, found: p.found};
      changed();
      const how = {snap: "snapped (the tracker's snap)", dot: "moved to the detected dot"}[p.how];
      FC.status(p.found ? `${name} (${view}) ${how}, ${p.moved_px.toFixed(2)} px from the click`
                        : `${name} (${view}): no dot of its colour near the click: kept where clicked`,
                p.found ? "ok" : "warn");
    }
  }).catch((e) => FC.status(`snap failed: ${e.message}`, "error")).finally(() => { S.pending--; render(); });
}

/** Snap every placed position not placed by hand (one request; one undoable edit). */
async function snapAll() {
  await flush();
  const todo = [];
  markers().forEach((m) => {
    for (const [v, uv] of Object.entries(m.initial)) if (!(m.manual || []).includes(v)) todo.push({marker: m.name, uv, view: v});
  });
  if (!todo.length) return FC.status("nothing placed to snap", "warn");
  try {
    const r = await FC.api("POST", "/api/snap", {points: todo});
    let moved = 0, kept = 0;
    edit((d) => r.points.forEach((p, k) => {
      const m = d.markers.find((q) => q.name === todo[k].marker);
      if (p.found) { m.initial[todo[k].view] = p.uv; if (p.moved_px > 0.05) moved++; } else kept++;
    }));
    FC.status(`snapped ${todo.length - kept} positions (${moved} moved), ${kept} with no dot near them kept`, kept ? "warn" : "ok");
  } catch (e) { FC.status(`snap failed: ${e.message}`, "error"); }
}

async function propose() {
  await flush();
  FC.status("proposing the mirror positions from the front view…");
  try {
    const r = await FC.api("POST", "/api/propose", {});
    S.proposals = r.proposals;
    const good = r.proposals.filter((p) => p.confidence >= S.info.accept_confidence).length;
    FC.status(`${r.proposals.length} mirror positions proposed, ${good} confident enough to accept (A)`, "ok");
  } catch (e) { FC.status(e.message, "error"); }
  render();
}
function acceptProposals() {
  const good = S.proposals.filter((p) => p.confidence >= S.info.accept_confidence);
  if (!good.length) return FC.status("no confident proposals to accept (Propose mirrors first)", "warn");
  edit((d) => {
    for (const p of good) {
      const m = d.markers.find((q) => q.name === p.marker);
      if (!m || m.initial[p.view] || m.invisible.includes(p.view)) continue;
      m.initial[p.view] = p.uv;
    }
  });
  S.proposals = S.proposals.filter((p) => !good.includes(p));
  FC.status(`accepted ${good.length} proposed positions`, "ok");
  advance();
  render();
}

// --------------------------------------------------------------------- pointer handling
let drag = null;
function nearest(list, sx, sy, radius) {
  let best = null, bestD = radius;
  for (const it of list) {
    const [px, py] = viewer.toScreen(it.x, it.y);
    const d = Math.hypot(px - sx, py - sy);
    if (d <= bestD) { best = it; bestD = d; }
  }
  return best;
}
function placedPoints() {
  const out = [];
  markers().forEach((m, i) => { for (const [v, uv] of Object.entries(m.initial)) out.push({i, v, x: uv[0], y: uv[1]}); });
  return out;
}
function vertexPoints() {
  const out = [];
  for (const v of viewNames()) S.draft.views[v].forEach(([x, y], k) => out.push({v, k, x, y}));
  return out;
}
const handlers = {
  down(pt, e) {
    const [sx, sy] = viewer.toScreen(pt[0], pt[1]);
    if (S.mode === "polygons") {
      const hit = nearest(vertexPoints(), sx, sy, VERTEX_PICK_PX);
      if (!hit) return false;
      S.undo.push(snapshot()); S.redo = [];
      drag = {kind: "vertex", ...hit};
      return true;
    }
    if (e.altKey) return false;                             // Alt+click selects (below)
    // only the current marker's own positions are grabbed: in a dense mirror view a click
    // on a neighbour's dot must place, not pick up the neighbour
    const own = placedPoints().filter((p) => p.i === S.cursor.marker);
    const hit = nearest(own, sx, sy, MARKER_PICK_PX);
    if (!hit) return false;
    drag = {kind: "marker", ...hit, before: snapshot()};
    return true;
  },
  move(pt) {
    if (!drag) return;
    if (drag.kind === "vertex") S.draft.views[drag.v][drag.k] = [pt[0], pt[1]];
    else {
      S.draft.markers[drag.i].initial[drag.v] = [pt[0], pt[1]];
      drag.moved = true;
    }
    render();
  },
  up(pt, e, moved) {
    const d = drag; drag = null;
    if (!d) return;
    if (d.kind === "vertex") {
      if (!moved) { S.undo.pop(); return; }
      S.draft.views[d.v][d.k] = [round2(pt[0]), round2(pt[1])];
      S.polygonsChanged = true;
      changed();
      FC.status(`${d.v} polygon corner ${d.k + 1} moved to (${pt[0].toFixed(1)}, ${pt[1].toFixed(1)})`, "ok");
      return;
    }
    if (!moved) { place(pt[0], pt[1]); return; }           // a click on it: placed again
    S.undo.push(d.before); S.redo = [];
    const m = S.draft.markers[d.i];
    m.initial[d.v] = [round2(pt[0]), round2(pt[1])];
    m.manual = [...new Set([...(m.manual || []), d.v])];
    changed();
    FC.status(`${m.name} (${d.v}) placed by hand at (${pt[0].toFixed(2)}, ${pt[1].toFixed(2)})`, "ok");
  },
  click(pt, e) {
    if (S.mode !== "markers") return;
    if (e.altKey) {                                        // Alt+click: select a placed marker
      const [sx, sy] = viewer.toScreen(pt[0], pt[1]);
      const hit = nearest(placedPoints(), sx, sy, 3 * MARKER_PICK_PX);
      if (hit) setCursor(hit.i, hit.v);
      return;
    }
    place(pt[0], pt[1]);
  },
  hover(pt) { S.hover = pt; updateFooter(); },
  draw,
};
const round2 = (x) => Math.round(x * 100) / 100;

// --------------------------------------------------------------------------------- drawing
function circle(ctx, x, y, r) { ctx.beginPath(); ctx.arc(x, y, r, 0, 2 * Math.PI); }
function draw(ctx, vw) {
  if (!S.draft) return;
  updateFooter();
  const z = vw.zoom;
  // view polygons
  for (const v of viewNames()) {
    const poly = S.draft.views[v];
    ctx.beginPath();
    poly.forEach(([x, y], k) => { const [sx, sy] = vw.toScreen(x, y); k ? ctx.lineTo(sx, sy) : ctx.moveTo(sx, sy); });
    ctx.closePath();
    ctx.strokeStyle = VIEW_COLOURS[v];
    ctx.lineWidth = v === S.cursor.view ? 2.5 : 1.2;
    ctx.setLineDash(S.mode === "polygons" ? [] : [6, 4]);
    ctx.stroke();
    ctx.setLineDash([]);
    const [lx, ly] = vw.toScreen(poly[0][0], poly[0][1]);
    ctx.fillStyle = VIEW_COLOURS[v];
    ctx.font = "bold 13px system-ui";
    ctx.fillText(v.replace("_", " "), lx + 6, ly + 16);
    if (S.mode === "polygons") {
      for (const [x, y] of poly) {
        const [sx, sy] = vw.toScreen(x, y);
        ctx.fillRect(sx - 5, sy - 5, 10, 10);
        ctx.strokeStyle = "#000"; ctx.lineWidth = 1; ctx.strokeRect(sx - 5, sy - 5, 10, 10);
      }
    }
  }
  // detected dots: a thin ring in their palette colour
  if (S.dots && document.getElementById("show-dots").checked) {
    const r = Math.max(4, 0.5 * S.dots.diameter_px * z + 2);
    ctx.lineWidth = 1;
    for (const [v, list] of Object.entries(S.dots.views)) {
      for (const d of list) {
        const [sx, sy] = vw.toScreen(d.uv[0], d.uv[1]);
        circle(ctx, sx, sy, r);
        // a silhouette fragment scores low (dots.py): drawn faint, the user's eye decides
        ctx.strokeStyle = d.score >= LOW_DOT_SCORE ? "rgba(255,255,255,0.8)" : "rgba(255,255,255,0.25)";
        ctx.stroke();
      }
    }
  }
  // proposals: dashed rings in the marker's colour
  ctx.setLineDash([3, 3]);
  for (const p of S.proposals) {
    const m = markers().find((q) => q.name === p.marker);
    if (!m || m.initial[p.view]) continue;
    const [sx, sy] = vw.toScreen(p.uv[0], p.uv[1]);
    circle(ctx, sx, sy, 7);
    ctx.strokeStyle = p.confidence >= S.info.accept_confidence ? m.colour : "#ff5d5d";
    ctx.lineWidth = 2;
    ctx.stroke();
  }
  ctx.setLineDash([]);
  // the last snap: from the click to the dot centre
  if (S.lastSnap) {
    const [ax, ay] = vw.toScreen(...S.lastSnap.from), [bx, by] = vw.toScreen(...S.lastSnap.to);
    ctx.strokeStyle = S.lastSnap.found ? "#3ecf8e" : "#ff5d5d";
    ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(ax - 4, ay); ctx.lineTo(ax + 4, ay); ctx.moveTo(ax, ay - 4); ctx.lineTo(ax, ay + 4);
    ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
  }
  // placed markers
  const names = document.getElementById("show-names").checked || z >= 3;
  ctx.font = "11px system-ui";
  markers().forEach((m, i) => {
    for (const [v, uv] of Object.entries(m.initial)) {
      const [sx, sy] = vw.toScreen(uv[0], uv[1]);
      const cur = i === S.cursor.marker;
      circle(ctx, sx, sy, cur ? 5 : 3.5);
      ctx.fillStyle = m.colour;
      ctx.fill();
      ctx.lineWidth = cur ? 2.5 : 1.2;
      ctx.strokeStyle = cur ? "#ffd43b" : (m.manual && m.manual.includes(v) ? "#ffd43b" : "#000");
      ctx.stroke();
      if (names || cur) {
        ctx.fillStyle = cur ? "#ffd43b" : "#fff";
        ctx.fillText(m.name, sx + 7, sy - 5);
      }
    }
  });
  // highlight of the item the validator named
  if (S.error && S.error.item && S.error.item.kind === "marker") {
    const m = markers()[S.error.item.index];
    for (const uv of Object.values((m && m.initial) || {})) {
      const [sx, sy] = vw.toScreen(uv[0], uv[1]);
      circle(ctx, sx, sy, 12); ctx.strokeStyle = "#ff5d5d"; ctx.lineWidth = 2.5; ctx.stroke();
    }
  }
}

// ------------------------------------------------------------------------------- the panel
function render() {
  if (!S.draft) return;
  const miss = missingCount();
  const el = document.getElementById("missing");
  el.textContent = miss ? `missing: ${miss}` : "all placed";
  el.dataset.count = String(miss);
  el.classList.toggle("done", miss === 0);
  el.title = "markers x views neither placed nor marked invisible";
  const pend = document.getElementById("pending");
  pend.dataset.count = String(S.pending);
  pend.textContent = S.pending ? `snapping ${S.pending}…` : "";
  const m = markers()[S.cursor.marker];
  const cur = document.getElementById("current");
  cur.textContent = `${m.name} · ${S.cursor.view.replace("_", " ")}`;
  cur.dataset.marker = m.name;
  cur.dataset.view = S.cursor.view;
  document.getElementById("cursor-card").replaceChildren(
    FC.el("span", {class: "swatch", style: `background:${m.colour}`}), " ", FC.el("b", {}, m.name),
    ` ${m.region} · `, FC.el("span", {style: `color:${VIEW_COLOURS[S.cursor.view]}`}, S.cursor.view.replace("_", " ")),
    " ", FC.el("span", {class: "dim"}, `(${mstate(m, S.cursor.view)})`));
  document.getElementById("undo").disabled = !S.undo.length;
  document.getElementById("redo").disabled = !S.redo.length;
  const good = S.proposals.filter((p) => p.confidence >= S.info.accept_confidence).length;
  const acc = document.getElementById("accept");
  acc.disabled = !good;
  acc.textContent = good ? `Accept ${good} proposed` : "Accept proposed";
  renderMarkers();
  renderRulers();
  renderViews();
  document.getElementById("session-name").value = S.draft.name;
  viewer.redraw();
}

// The list is built once per layout and updated in place (an edit changes a few cells; a
// rebuild of ~60 rows per click would cost more than the click).
let tableKey = "", tableRows = [];
const SYMBOLS = {placed: "●", manual: "●", proposed: "○", invisible: "–", missing: "·"};
function buildMarkerTable(vs) {
  const table = document.getElementById("markers");
  table.tHead.replaceChildren(FC.el("tr", {}, FC.el("th", {}, ""), FC.el("th", {}, "name"), FC.el("th", {}, "region"),
    ...vs.map((v) => FC.el("th", {title: v, style: `color:${VIEW_COLOURS[v]}`}, v === "front" ? "F" : v === "mirror_left" ? "L" : "R")),
    FC.el("th", {title: "rigid head set (section 4.2)"}, "R"), FC.el("th", {}, "")));
  tableRows = markers().map((m, i) => {
    const cells = vs.map((v) => FC.el("td", {class: "cell", dataset: {view: v},
                                             onclick: (e) => { e.stopPropagation(); setCursor(i, v); }}));
    const rigid = FC.el("input", {type: "checkbox", class: "rigid", onclick: (e) => e.stopPropagation(),
      onchange: (e) => edit((d) => {
        d.rigid_markers = d.rigid_markers.filter((n) => n !== m.name);
        if (e.target.checked) d.rigid_markers.push(m.name);
      })});
    const err = FC.el("td", {class: "err"});
    const row = FC.el("tr", {id: `m-${i}`, dataset: {name: m.name}, onclick: () => setCursor(i)},
      FC.el("td", {}, FC.el("span", {class: "swatch", style: `background:${m.colour}`})),
      FC.el("td", {}, m.name), FC.el("td", {class: "dim"}, m.region), ...cells, FC.el("td", {}, rigid), err);
    return {row, cells, rigid, err};
  });
  table.tBodies[0].replaceChildren(...tableRows.map((r) => r.row));
}
function renderMarkers() {
  const vs = viewNames();
  const key = vs.join() + "|" + markers().map((m) => `${m.name} ${m.region} ${m.colour}`).join();
  if (key !== tableKey) { buildMarkerTable(vs); tableKey = key; }
  const rigid = new Set(S.draft.rigid_markers);
  const err = S.error && S.error.item;
  markers().forEach((m, i) => {
    const r = tableRows[i];
    const bad = err && err.kind === "marker" && err.index === i;
    const badRigid = err && err.kind === "rigid" && (err.index === undefined ? rigid.has(m.name)
                                                      : S.draft.rigid_markers[err.index] === m.name);
    r.row.className = (i === S.cursor.marker ? "cur " : "") + (bad || badRigid ? "bad" : "");
    vs.forEach((v, k) => {
      const st = mstate(m, v), cell = r.cells[k];
      cell.className = `cell ${st}` + (i === S.cursor.marker && v === S.cursor.view ? " curcell" : "");
      cell.dataset.state = st;
      cell.title = `${v}: ${st}`;
      cell.textContent = SYMBOLS[st];
    });
    r.rigid.checked = rigid.has(m.name);
    r.err.textContent = bad || badRigid ? S.error.error : "";
  });
}

let viewsKey = "";
function renderViews() {
  const counts = {};
  for (const v of viewNames()) counts[v] = markers().filter((m) => m.initial[v]).length;
  const key = JSON.stringify([counts, S.error]);
  if (key === viewsKey) return;
  viewsKey = key;
  const err = S.error && S.error.item;
  document.getElementById("views").replaceChildren(...viewNames().map((v) => {
    const bad = err && err.kind === "view" && err.name === v;
    return FC.el("div", {id: `view-${v}`, class: `view-row${bad ? " bad" : ""}`},
      FC.el("span", {class: "swatch", style: `background:${VIEW_COLOURS[v]}`}), ` ${v}: `,
      `${S.draft.views[v].length} corners, ${counts[v]} markers placed`,
      bad ? FC.el("div", {class: "err"}, S.error.error) : null);
  }));
}

let rulersKey = "";
function renderRulers() {
  const key = JSON.stringify([S.draft.rulers, S.error]);
  if (key === rulersKey) return;                    // keep the focus of a field being typed in
  rulersKey = key;
  const box = document.getElementById("rulers");
  box.innerHTML = "";
  const names = markers().map((m) => m.name);
  const err = S.error && S.error.item;
  S.draft.rulers.forEach((r, k) => {
    const pick = (j) => FC.el("select", {class: `ruler-${j === 0 ? "a" : "b"}`,
      onchange: (e) => edit((d) => { d.rulers[k].markers[j] = e.target.value; })},
      ...names.map((n) => FC.el("option", {value: n, selected: r.markers[j] === n}, n)));
    const bad = err && err.kind === "ruler" && err.index === k;
    box.append(FC.el("div", {class: `ruler${bad ? " bad" : ""}`, id: `ruler-${k}`},
      pick(0), pick(1),
      FC.el("input", {type: "number", class: "ruler-length", step: "any", value: r.length_mm,
        onchange: (e) => edit((d) => { d.rulers[k].length_mm = e.target.value === "" ? null : Number(e.target.value); })}),
      "mm",
      FC.el("button", {title: "remove this ruler", onclick: () => edit((d) => { d.rulers.splice(k, 1); })}, "✕"),
      bad ? FC.el("div", {class: "err"}, S.error.error) : null));
  });
}

function showSaveError(message) {
  const box = document.getElementById("save-error");
  box.hidden = !message;
  box.textContent = message || "";
}
function updateFooter() {
  const f = document.getElementById("footer");
  if (!S.info) return;
  const h = S.hover ? `(${S.hover[0].toFixed(2)}, ${S.hover[1].toFixed(2)}) px` : "";
  f.textContent = `${S.info.source} · frame ${S.info.frame}${S.info.frame_count ? " of " + S.info.frame_count : ""} · ` +
    `${S.info.width}x${S.info.height} · zoom ${viewer.zoom.toFixed(2)} ${h} · saves to ${S.info.folder}/`;
}

// ----------------------------------------------------------------------- validate and save
function applyProblem(problem) {
  S.error = problem;
  showSaveError(problem ? problem.error : "");
  render();
  if (problem && problem.item) {
    const it = problem.item;
    const target = it.kind === "marker" ? document.getElementById(`m-${it.index}`)
                 : it.kind === "ruler" ? document.getElementById(`ruler-${it.index}`)
                 : it.kind === "view" ? document.getElementById(`view-${it.name}`) : null;
    if (target) target.scrollIntoView({block: "center"});
    if (it.kind === "marker") setCursor(it.index, it.view || S.cursor.view);
  }
}
async function validate() {
  await flush();
  try {
    const r = await FC.api("POST", "/api/validate", {draft: S.draft, path: outName()});
    if (r.ok) {
      applyProblem(null);
      FC.status(`valid: ${r.markers} markers${r.missing ? `, ${r.missing} marker views still missing` : ""}`, r.missing ? "warn" : "ok");
    } else { applyProblem(r); FC.status("not valid: see the message in the panel", "error"); }
  } catch (e) { FC.status(e.message, "error"); }
}
const outName = () => document.getElementById("out-name").value.trim();
async function save(overwrite = false) {
  await flush();
  if (S.stale) return FC.status("another tab changed this session: reload the page", "error");
  const body = {revision: S.revision, draft: S.draft, path: outName(), overwrite};
  try {
    const r = await FC.api("POST", "/api/save", body);
    S.revision = r.revision;
    applyProblem(null);
    const note = r.missing ? ` (${r.missing} marker views still missing)` : "";
    FC.status(`saved ${r.path}${note}`, r.missing ? "warn" : "ok");
    document.body.dataset.saved = r.path;
    S.unsaved = false;
  } catch (e) {
    if (e.body && e.body.revision !== undefined) S.revision = e.body.revision;
    if (e.status === 409 && e.body.exists) {
      if (window.confirm(`${e.message}`)) return save(true);
      return FC.status("not saved (the file exists)", "warn");
    }
    if (e.status === 409 && e.body.stale) { S.stale = true; showSaveError(e.message); return FC.status(e.message, "error"); }
    if (e.status === 400 && e.body.item) { applyProblem(e.body); return FC.status("not saved: the session is not valid (see the panel)", "error"); }
    showSaveError(e.message);
    FC.status(`not saved: ${e.message}`, "error");
  }
}

// ----------------------------------------------------------------------------- start-up
async function loadDots() {
  try {
    S.dots = await FC.api("GET", "/api/dots");
    const n = Object.values(S.dots.views).reduce((a, l) => a + l.length, 0);
    document.body.dataset.dots = String(n);
    viewer.redraw();
  } catch (e) { FC.status(`dot detection failed: ${e.message}`, "error"); }
}
async function start() {
  viewer = new FC.Viewer(document.getElementById("view"), handlers);
  window.fcSetup = {viewer, state: S};
  try {
    S.info = await FC.api("GET", "/api/info");
    const d = await FC.api("GET", "/api/draft");
    S.draft = d.draft; S.revision = d.revision;
    for (const m of S.draft.markers) { m.invisible = m.invisible || []; m.initial = m.initial || {}; }
    document.getElementById("source").textContent = `${S.info.source} · frame ${S.info.frame}`;
    document.getElementById("out-name").value = S.info.out_name;
    document.getElementById("warnings").replaceChildren(...S.info.warnings.map((w) => FC.el("div", {}, w)));
    const img = await FC.loadImage(`/api/frame/${S.info.frame}.png`);
    viewer.setImage(img, true);
    S.cursor = {marker: 0, view: viewNames()[0]};
    if (S.draft.markers[0].initial[S.cursor.view] || S.draft.markers[0].invisible.includes(S.cursor.view)) advance();
    render();
    updateFooter();
    await loadDots();
    FC.status("click the current marker's dot; the view is the polygon you click in", "info");
    document.body.dataset.ready = "1";
  } catch (e) {
    FC.status(e.message, "error");
    showSaveError(e.message);
  }
}

function setMode(mode) {
  S.mode = mode;
  // the dots are detected again inside the edited polygons once the editing is done
  if (mode === "markers" && S.polygonsChanged) { S.dirty = true; sync(); }
  for (const b of document.querySelectorAll("#mode button")) b.classList.toggle("active", b.dataset.mode === mode);
  viewer.canvas.style.cursor = mode === "polygons" ? "move" : "crosshair";
  viewer.redraw();
}

document.getElementById("prev").onclick = () => setCursor(S.cursor.marker - 1);
document.getElementById("next").onclick = () => setCursor(S.cursor.marker + 1);
document.getElementById("skip").onclick = skipView;
document.getElementById("invisible").onclick = markInvisible;
document.getElementById("unplace").onclick = unplace;
document.getElementById("undo").onclick = undo;
document.getElementById("redo").onclick = redo;
document.getElementById("propose").onclick = propose;
document.getElementById("accept").onclick = acceptProposals;
document.getElementById("snap-all").onclick = snapAll;
document.getElementById("validate").onclick = validate;
document.getElementById("save").onclick = () => save(false);
document.getElementById("add-ruler").onclick = () => edit((d) => {
  const names = d.markers.map((m) => m.name);
  d.rulers.push({markers: [names[0], names[1]], length_mm: 10});
});
document.getElementById("session-name").onchange = (e) => edit((d) => { d.name = e.target.value; });
document.getElementById("show-dots").onchange = () => viewer.redraw();
document.getElementById("show-names").onchange = () => viewer.redraw();
for (const b of document.querySelectorAll("#mode button")) b.onclick = () => setMode(b.dataset.mode);
FC.shortcuts({
  n: () => setCursor(S.cursor.marker + 1), ArrowDown: () => setCursor(S.cursor.marker + 1),
  p: () => setCursor(S.cursor.marker - 1), ArrowUp: () => setCursor(S.cursor.marker - 1),
  s: skipView, i: markInvisible, Delete: unplace, a: acceptProposals,
  e: () => setMode(S.mode === "polygons" ? "markers" : "polygons"),
  "Ctrl+z": undo, "Ctrl+y": redo, "Ctrl+Shift+z": redo, "Ctrl+s": () => save(false),
  "+": () => viewer.zoomAt(1.25), "=": () => viewer.zoomAt(1.25), "-": () => viewer.zoomAt(0.8), "0": () => viewer.fit(),
});
// the draft outlives a reload (it is the server's), not the server: ask before leaving unsaved
window.addEventListener("beforeunload", (e) => { if (S.unsaved) { e.preventDefault(); e.returnValue = ""; } });
start();
