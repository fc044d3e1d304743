// The review page of `facecap label --review DIR`: scrub a processed take with each view's 2D
// tracks drawn over the frames (coloured by status), the reprojection residuals as a strip chart,
// the problem frames (a marker lost or jumped) marked on the scrubber; drag a marker onto its dot
// (snapped by the tracker's own snap) or mark it occluded to make a correction, and save the
// corrections file that `facecap process --corrections FILE` applies. Uses common.js (FC).
"use strict";

(() => {
  const STATUS_COLOUR = {m: "#3ecf8e", p: "#f5b73b", l: "#ff5d5d"};
  const CORRECTED_COLOUR = "#ffffff";
  const TRAIL_FRAMES = 12;          // frames of track drawn behind each marker
  const MARKER_RADIUS_PX = 5;       // screen px of a marker's ring at any zoom
  const HIT_PX = 10;                // a press this close (screen px) to a marker grabs it
  const VIEW_SHORT = {front: "F", mirror_left: "L", mirror_right: "R"};

  const S = {
    info: null, tracks: null, residuals: null, problems: [], problemAt: new Map(),
    frame: 0, shown: -1, corrections: [], version: null, overwriteOK: false, dirty: false,
    selected: null,                 // {view, marker} indices
    drag: null,                     // {view, marker, pt}
    badItem: null,                  // index of the correction the server refused
    placing: null,                  // {view, marker}: the next click on the frame places it
  };
  const $ = (id) => document.getElementById(id);
  const key = (f, v, m) => `${f}|${v}|${m}`;

  // ------------------------------------------------------------------------- data access
  function statusAt(v, m, f) { return S.tracks.views[v].markers[m].status[f]; }
  function posAt(v, m, f) {
    const t = S.tracks.views[v].markers[m];
    return t.x[f] === null ? null : [t.x[f], t.y[f]];
  }
  /** The last tracked position of a marker at or before frame f (for a lost marker). */
  function lastKnown(v, m, f) {
    for (let g = f; g >= 0; g--) { const p = posAt(v, m, g); if (p) return p; }
    return null;
  }
  function correctionAt(f, v, m) {
    const name = S.info.markers[m].name, view = S.info.views[v];
    return S.corrections.find((c) => c.frame === f && c.view === view && c.marker === name);
  }
  /** What is drawn for (view, marker) at the current frame: {pt, kind} or null. */
  function shownMarker(v, m) {
    const f = S.frame;
    if (S.drag && S.drag.view === v && S.drag.marker === m) return {pt: S.drag.pt, kind: "drag"};
    const c = correctionAt(f, v, m);
    if (c && c.uv) return {pt: c.uv, kind: "corrected"};
    const s = statusAt(v, m, f);
    const pt = s === "l" ? lastKnown(v, m, f) : posAt(v, m, f);
    if (!pt) return null;
    return {pt, kind: c ? "occluded" : s};
  }

  // ---------------------------------------------------------------------------- drawing
  function draw(ctx, viewer) {
    if (!S.tracks) return;
    const nv = S.info.views.length, nm = S.info.markers.length, f = S.frame;
    const showTrails = $("show-trails").checked, showNames = $("show-names").checked;
    ctx.lineWidth = 1.5;
    if (showTrails) {
      for (let v = 0; v < nv; v++) for (let m = 0; m < nm; m++) {
        ctx.beginPath();
        let open = false;
        for (let g = Math.max(0, f - TRAIL_FRAMES); g <= f; g++) {
          const p = posAt(v, m, g);
          if (!p) { open = false; continue; }
          const [sx, sy] = viewer.toScreen(p[0], p[1]);
          if (open) ctx.lineTo(sx, sy); else ctx.moveTo(sx, sy);
          open = true;
        }
        ctx.strokeStyle = STATUS_COLOUR[statusAt(v, m, f)] + "88";
        ctx.stroke();
      }
    }
    const r = MARKER_RADIUS_PX;
    for (let v = 0; v < nv; v++) for (let m = 0; m < nm; m++) {
      const sh = shownMarker(v, m);
      if (!sh) continue;
      const [sx, sy] = viewer.toScreen(sh.pt[0], sh.pt[1]);
      const sel = S.selected && S.selected.view === v && S.selected.marker === m;
      ctx.lineWidth = sel ? 3 : 2;
      if (sh.kind === "l" || sh.kind === "occluded") {
        ctx.strokeStyle = sh.kind === "l" ? STATUS_COLOUR.l : "#aab";
        ctx.beginPath();
        ctx.moveTo(sx - r, sy - r); ctx.lineTo(sx + r, sy + r);
        ctx.moveTo(sx + r, sy - r); ctx.lineTo(sx - r, sy + r);
        ctx.stroke();
      } else {
        ctx.strokeStyle = sh.kind === "corrected" || sh.kind === "drag" ? CORRECTED_COLOUR
          : STATUS_COLOUR[sh.kind];
        ctx.beginPath();
        ctx.arc(sx, sy, r, 0, 2 * Math.PI);
        ctx.stroke();
        if (sh.kind === "corrected" || sh.kind === "drag") {
          ctx.beginPath(); ctx.arc(sx, sy, r + 3, 0, 2 * Math.PI); ctx.stroke();
        }
      }
      if (sel) {
        ctx.strokeStyle = "#4aa3ff";
        ctx.lineWidth = 1.5;
        ctx.beginPath(); ctx.arc(sx, sy, r + 7, 0, 2 * Math.PI); ctx.stroke();
      }
      if (showNames || sel) {
        ctx.fillStyle = "#fff";
        ctx.font = "11px system-ui, sans-serif";
        ctx.fillText(`${S.info.markers[m].name} ${VIEW_SHORT[S.info.views[v]]}`, sx + r + 4, sy - r);
      }
    }
  }

  /** The marker drawn nearest to screen point s (within HIT_PX), or null. */
  function hit(viewer, s) {
    let best = null, bestD = HIT_PX;
    const nv = S.info.views.length, nm = S.info.markers.length;
    for (let v = 0; v < nv; v++) for (let m = 0; m < nm; m++) {
      const sh = shownMarker(v, m);
      if (!sh) continue;
      const [sx, sy] = viewer.toScreen(sh.pt[0], sh.pt[1]);
      const d = Math.hypot(sx - s[0], sy - s[1]);
      if (d < bestD) { bestD = d; best = {view: v, marker: m}; }
    }
    return best;
  }

  // ------------------------------------------------------------------- timeline (footer)
  function drawChart() {
    const c = $("chart"), ctx = c.getContext("2d"), dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const n = S.info.frames, res = S.residuals;
    const xOf = (f) => (n <= 1 ? w / 2 : 6 + (w - 12) * f / (n - 1));
    ctx.fillStyle = "#9aa1ab"; ctx.font = "11px system-ui, sans-serif";
    if (!res.available) {
      ctx.fillText("no reprojection residuals (no markers_3d.csv / mirrors.yaml in this run)", 8, h / 2);
    } else {
      const vals = res.max_px.filter((v) => v !== null);
      const top = Math.max(1, ...vals) * 1.1;
      const yOf = (v) => h - 4 - (h - 16) * v / top;
      ctx.fillText(`residual px (max ${top.toFixed(1)})  — RMS line, worst dots`, 8, 11);
      ctx.fillStyle = "#f5b73b99";
      res.max_px.forEach((v, f) => { if (v !== null) ctx.fillRect(xOf(f) - 1, yOf(v) - 1, 2.5, 2.5); });
      ctx.strokeStyle = "#4aa3ff"; ctx.lineWidth = 1.5; ctx.beginPath();
      let open = false;
      res.rms_px.forEach((v, f) => {
        if (v === null) { open = false; return; }
        if (open) ctx.lineTo(xOf(f), yOf(v)); else ctx.moveTo(xOf(f), yOf(v));
        open = true;
      });
      ctx.stroke();
    }
    ctx.strokeStyle = "#ffffff"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(xOf(S.frame), 0); ctx.lineTo(xOf(S.frame), h); ctx.stroke();
    drawProblems(xOf);
  }

  function drawProblems(xOf) {
    const c = $("problems"), ctx = c.getContext("2d"), dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = "#2d3138"; ctx.fillRect(0, 0, w, h);
    const tick = Math.max(2, (w - 12) / Math.max(1, S.info.frames) * 0.8);
    for (const p of S.problems) {
      ctx.fillStyle = p.lost.length ? "#ff5d5d" : p.jumped.length ? "#f5b73b" : "#b68cff";
      ctx.fillRect(xOf(p.frame) - tick / 2, 0, tick, h * 0.65);
    }
    ctx.fillStyle = "#ffffff";
    for (const f of new Set(S.corrections.map((c) => c.frame))) {
      ctx.fillRect(xOf(f) - tick / 2, h * 0.7, tick, h * 0.3);
    }
  }

  // ------------------------------------------------------------------------- the frames
  let viewer;
  async function goto(f) {
    const n = S.info.frames;
    f = Math.max(0, Math.min(n - 1, f | 0));
    S.frame = f;
    $("frame-index").textContent = String(f);
    $("scrub").value = String(f);
    document.body.dataset.frame = String(f);
    updateFramePanel();
    drawChart();
    viewer.redraw();
    try {
      const img = await FC.loadImage(`/api/frame/${f}`);
      if (S.frame !== f) return;               // a later request superseded this one
      viewer.setImage(img);
      S.shown = f;
      document.body.dataset.shownFrame = String(f);
    } catch (e) {
      FC.status(e.message, "error");
    }
  }

  function stepProblem(dir) {
    const fs = S.problems.map((p) => p.frame);
    const next = dir > 0 ? fs.find((f) => f > S.frame) : fs.reverse().find((f) => f < S.frame);
    if (next === undefined) FC.status(`no problem frame ${dir > 0 ? "after" : "before"} ${S.frame}`, "info");
    else goto(next);
  }

  function markerLabel(v, m) { return `${S.info.markers[m].name} (${S.info.views[v]})`; }

  function updateFramePanel() {
    const p = S.problemAt.get(S.frame);
    const box = $("frame-problems");
    box.textContent = "";
    const res = S.residuals && S.residuals.rms_px[S.frame];
    $("frame-note").textContent = res === null || res === undefined ? "" :
      `residual RMS ${res.toFixed(2)} px, worst ${S.residuals.max_px[S.frame].toFixed(2)} px`;
    if (!p) { box.append("no marker lost, jumped or off its 3D point here"); updateSelected(); return; }
    const add = (label, v, m, extra) => box.append(FC.el("div", {class: `problem ${label.split(" ")[0].replace(":", "")}`,
      onclick: () => select({view: v, marker: m})}, `${label} ${markerLabel(v, m)}${extra || ""}`));
    p.lost.forEach(([v, m]) => add("lost:", v, m));
    p.jumped.forEach(([v, m, d]) => add("jumped:", v, m, ` by ${d} px`));
    p.off.forEach(([v, m, d]) => add("off its 3D point:", v, m, ` by ${d} px`));
    updateSelected();
  }

  function select(sel) {
    S.selected = sel;
    if (sel) {                         // the Place controls follow the selection
      $("place-marker").value = String(sel.marker);
      $("place-view").value = String(sel.view);
    }
    updateSelected();
    viewer.redraw();
  }

  function updateSelected() {
    const box = $("selected");
    if (!S.selected || !S.info) { box.textContent = "click a marker (or drag it onto its dot)"; return; }
    const {view: v, marker: m} = S.selected, f = S.frame;
    const mk = S.info.markers[m];
    const st = {m: "measured", p: "predicted", l: "lost"}[statusAt(v, m, f)];
    const p = posAt(v, m, f);
    const c = correctionAt(f, v, m);
    box.textContent = "";
    box.append(FC.el("span", {class: "swatch", "data-colour": mk.colour}), " ",
      FC.el("b", {}, mk.name), ` ${S.info.views[v]} · ${mk.region}`,
      FC.el("div", {class: "dim"}, `frame ${f}: ${st}` + (p ? ` at (${p[0].toFixed(1)}, ${p[1].toFixed(1)})` : "")),
      c ? FC.el("div", {class: "corrected-note"}, c.uv ? `corrected to (${c.uv[0].toFixed(1)}, ${c.uv[1].toFixed(1)})`
        : "corrected: occluded from here") : "");
    for (const s of box.querySelectorAll(".swatch")) s.style.background = s.dataset.colour;
  }

  // ------------------------------------------------------------------------ corrections
  function setCorrection(entry) {
    const i = S.corrections.findIndex((c) => c.frame === entry.frame && c.view === entry.view
                                            && c.marker === entry.marker);
    if (i >= 0) S.corrections.splice(i, 1, entry); else S.corrections.push(entry);
    S.corrections.sort((a, b) => a.frame - b.frame || a.view.localeCompare(b.view)
                                 || a.marker.localeCompare(b.marker));
    S.dirty = true;
    S.badItem = null;
    renderCorrections();
  }

  function removeCorrection(entry) {
    S.corrections = S.corrections.filter((c) => c !== entry);
    S.dirty = true;
    S.badItem = null;
    renderCorrections();
  }

  function renderCorrections() {
    const box = $("corrections");
    box.textContent = "";
    $("corr-count").textContent = `(${S.corrections.length}${S.dirty ? ", not saved" : ""})`;
    S.corrections.forEach((c, i) => {
      const what = c.uv ? `→ (${c.uv[0].toFixed(1)}, ${c.uv[1].toFixed(1)})` : "occluded";
      box.append(FC.el("div", {class: "correction" + (i === S.badItem ? " bad" : ""),
                                dataset: {frame: String(c.frame), marker: c.marker, view: c.view}},
        FC.el("a", {href: "#", onclick: (e) => { e.preventDefault(); jumpTo(c); }},
              `f${c.frame} ${c.marker} ${VIEW_SHORT[c.view]} ${what}`),
        FC.el("button", {class: "x", title: "remove", onclick: () => removeCorrection(c)}, "×")));
    });
    updateSelected();
    if (S.info) drawChart();
    viewer.redraw();
  }

  function jumpTo(c) {
    select({view: S.info.views.indexOf(c.view), marker: S.info.markers.findIndex((m) => m.name === c.marker)});
    goto(c.frame);
  }

  async function dropAt(v, m, pt) {
    const entry = {frame: S.frame, marker: S.info.markers[m].name, view: S.info.views[v],
                   uv: [+pt[0].toFixed(3), +pt[1].toFixed(3)]};
    try {
      const r = await FC.api("POST", "/api/snap", entry);
      entry.uv = r.uv;
      setCorrection(entry);
      FC.status(r.found ? `${markerLabel(v, m)} snapped to its dot (${r.moved_px} px) at frame ${S.frame}`
        : `no dot of ${entry.marker}'s colour within ${S.info.snap_px} px: the tracker will start it as predicted`,
        r.found ? "ok" : "warn");
    } catch (e) {
      FC.status(e.message, "error");
    }
  }

  function occludeSelected() {
    if (!S.selected) { FC.status("select a marker first (click it)", "warn"); return; }
    const {view: v, marker: m} = S.selected;
    setCorrection({frame: S.frame, marker: S.info.markers[m].name, view: S.info.views[v], occluded: true});
    FC.status(`${markerLabel(v, m)} occluded from frame ${S.frame}`, "ok");
  }

  function armPlacing() {
    if (S.selected) {                 // P on a selected marker places that one
      $("place-marker").value = String(S.selected.marker);
      $("place-view").value = String(S.selected.view);
    }
    S.placing = {view: +$("place-view").value, marker: +$("place-marker").value};
    $("place").classList.add("active");
    FC.status(`click the dot of ${markerLabel(S.placing.view, S.placing.marker)} at frame ${S.frame} (Esc cancels)`, "info");
  }

  function removeSelected() {
    if (!S.selected) return;
    const c = correctionAt(S.frame, S.selected.view, S.selected.marker);
    if (c) removeCorrection(c);
  }

  /** Save: never replaces a file without the user's OK (once per page, and again whenever the
   *  file was written since this page read it: another tab or program; last save wins). */
  async function save() {
    const n = S.corrections.length;
    let overwrite = false;
    try {
      const cur = await FC.api("GET", "/api/corrections");
      if (cur.exists) {
        const changed = cur.version !== S.version;
        if (changed || !S.overwriteOK) {
          const msg = changed
            ? `${cur.path} was written since this page read it (another tab or program): replace it with these ${n} corrections?`
            : `${cur.path} exists: replace it with these ${n} corrections?`;
          if (!window.confirm(msg)) { FC.status("not saved: the file was kept", "warn"); return; }
        }
        overwrite = true;
      }
      const r = await FC.api("PUT", "/api/corrections", {corrections: S.corrections, version: S.version, overwrite});
      S.version = r.version;
      S.dirty = false;
      S.overwriteOK = true;          // the user has this file now: later saves replace it
      renderCorrections();
      $("save-hint").textContent = `then: ${r.command}`;
      FC.status(r.warning ? r.warning : `saved ${r.saved} corrections to ${r.path}`, r.warning ? "warn" : "ok");
      document.body.dataset.saved = String((+document.body.dataset.saved || 0) + 1);
    } catch (e) {
      S.badItem = e.body && Number.isInteger(e.body.item) ? e.body.item : null;
      renderCorrections();
      FC.status(e.status === 409 ? `not saved: ${e.message} (Save again to decide)` : e.message, "error");
    }
  }

  // ------------------------------------------------------------------------------ start
  async function start() {
    viewer = new FC.Viewer($("view"), {
      draw,
      down(pt, e) {
        const s = viewer.eventPoint(e), h = hit(viewer, s);
        if (!h) return false;
        select(h);
        S.drag = {view: h.view, marker: h.marker, pt};
        return true;
      },
      move(pt) { if (S.drag) { S.drag.pt = pt; viewer.redraw(); } },
      up(pt, e, moved) {
        const d = S.drag;
        S.drag = null;
        viewer.redraw();
        if (d && moved) dropAt(d.view, d.marker, pt);
      },
      click(pt, e) {
        if (S.placing) {               // a marker not drawn here (never placed in this view)
          const {view: v, marker: m} = S.placing;
          S.placing = null;
          $("place").classList.remove("active");
          select({view: v, marker: m});
          dropAt(v, m, pt);
          return;
        }
        select(hit(viewer, viewer.eventPoint(e)));
      },
    });
    try {
      [S.info, S.tracks, S.residuals] = await Promise.all([
        FC.api("GET", "/api/info"), FC.api("GET", "/api/tracks"), FC.api("GET", "/api/residuals")]);
      const probs = await FC.api("GET", "/api/problems");
      S.problems = probs.frames;
      S.problemAt = new Map(S.problems.map((p) => [p.frame, p]));
      const corr = await FC.api("GET", "/api/corrections");
      S.corrections = corr.corrections;
      S.version = corr.version;
      if (corr.error) FC.status(`${corr.error} (Save replaces it, after asking)`, "warn");
    } catch (e) {
      FC.status(e.message, "error");
      return;
    }
    const applied = S.info.corrections_applied;
    $("take").textContent = `${S.info.name} · ${S.info.folder}` +
      (applied ? ` · this run applied ${applied.applied} corrections` : "");
    $("frame-count").textContent = String(S.info.frames - 1);
    const scrub = $("scrub");
    scrub.max = String(S.info.frames - 1);
    scrub.addEventListener("input", () => goto(+scrub.value));
    scrub.addEventListener("change", () => scrub.blur());
    $("save").addEventListener("click", () => save());
    const pm = $("place-marker"), pv = $("place-view");
    S.info.markers.forEach((mk, i) => pm.append(FC.el("option", {value: String(i)}, mk.name)));
    S.info.views.forEach((v, i) => pv.append(FC.el("option", {value: String(i)}, v)));
    $("place").addEventListener("click", armPlacing);
    $("occlude").addEventListener("click", occludeSelected);
    $("remove").addEventListener("click", removeSelected);
    $("show-trails").addEventListener("change", () => viewer.redraw());
    $("show-names").addEventListener("change", () => viewer.redraw());
    new ResizeObserver(() => drawChart()).observe($("chart"));
    FC.shortcuts({
      ArrowRight: (e) => (e.shiftKey ? stepProblem(1) : goto(S.frame + 1)),
      ArrowLeft: (e) => (e.shiftKey ? stepProblem(-1) : goto(S.frame - 1)),
      Home: () => goto(0), End: () => goto(S.info.frames - 1),
      o: occludeSelected, Delete: removeSelected, Backspace: removeSelected, p: armPlacing,
      Escape: () => { S.placing = null; $("place").classList.remove("active"); FC.status("", "info"); },
      "0": () => viewer.fit(), "+": () => viewer.zoomAt(1.25), "-": () => viewer.zoomAt(0.8),
      "Ctrl+s": () => save(),
    });
    window.addEventListener("beforeunload", (e) => { if (S.dirty) { e.preventDefault(); e.returnValue = ""; } });
    const nProb = S.problems.length;
    FC.status(`${S.info.frames} frames, ${nProb} problem frame${nProb === 1 ? "" : "s"}` +
              (S.corrections.length ? `, ${S.corrections.length} corrections loaded` : ""), "info");
    renderCorrections();
    await goto(0);
    document.body.dataset.ready = "1";
  }

  // for the browser tests (tests/label_browser.py's canvas_point uses .viewer): the state, and
  // where a marker is drawn in page coordinates
  window.fcReview = {
    state: S,
    goto,
    get viewer() { return viewer; },
    pageXY(view, marker) {
      const sh = shownMarker(view, marker);
      if (!sh) return null;
      const [sx, sy] = viewer.toScreen(sh.pt[0], sh.pt[1]);
      const r = viewer.canvas.getBoundingClientRect();
      return [r.left + sx, r.top + sy];
    },
    pageOfImage(x, y) {
      const [sx, sy] = viewer.toScreen(x, y);
      const r = viewer.canvas.getBoundingClientRect();
      return [r.left + sx, r.top + sy];
    },
  };
  start();
})();
