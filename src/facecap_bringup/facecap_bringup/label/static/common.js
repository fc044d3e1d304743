// Shared by the facecap label pages (set-up and review): JSON calls, a zoomable/pannable frame
// viewer for sub-pixel work, keyboard shortcuts, a status line. Plain ES2017, no dependencies.
//
// Image coordinates are OpenCV's: pixel (i, j) has its centre at x = i, y = j, so a dot centre
// from the detector is drawn exactly where the tracker sees it. Screen coordinates are CSS pixels
// relative to the canvas' top-left corner.
"use strict";

const FC = (() => {
  // ------------------------------------------------------------------------------ JSON calls
  /** fetch JSON; resolves to the parsed body, rejects with an Error carrying .status and .body
   *  (the server's {"error": ...} object) on a non-2xx answer. */
  async function api(method, path, body) {
    const init = {method, headers: {}};
    if (body !== undefined) {
      init.headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    let resp;
    try {
      resp = await fetch(path, init);
    } catch (e) {
      const err = new Error("the facecap label server is not answering (was it stopped?)");
      err.status = 0;
      err.body = {error: err.message};
      throw err;
    }
    const text = await resp.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch (e) { data = {error: text}; }
    if (!resp.ok) {
      const err = new Error((data && data.error) || `${resp.status} ${resp.statusText}`);
      err.status = resp.status;
      err.body = data || {};
      throw err;
    }
    return data;
  }

  /** Load an image (resolves to an HTMLImageElement, rejects with a one-line Error). */
  function loadImage(url) {
    return new Promise((resolve, reject) => {
      const img = new Image();
      img.onload = () => resolve(img);
      img.onerror = () => reject(new Error(`cannot load ${url}`));
      img.src = url;
    });
  }

  // ---------------------------------------------------------------------------- the viewer
  const MIN_ZOOM = 0.05, MAX_ZOOM = 64;
  const WHEEL_STEP = 1.0015;       // zoom factor per wheel delta unit (a notch ~ x1.2)
  const PIXELATED_ZOOM = 3;        // above this, pixels drawn as squares (sub-pixel placement)
  const DRAG_THRESHOLD_PX = 3;     // a press that moves less is a click

  /**
   * A canvas showing one image with zoom (wheel, +/-, "0" fits) and pan (right or middle drag,
   * or Shift + left drag). Left button: handlers.down(pt, ev) -> true to start a drag (then
   * handlers.move(pt, ev) and handlers.up(pt, ev)), else handlers.click(pt, ev) on release
   * without moving. handlers.draw(ctx, viewer) paints overlays after the image in SCREEN space
   * (use viewer.toScreen). pt = [x, y] in image coordinates.
   */
  class Viewer {
    constructor(canvas, handlers = {}) {
      this.canvas = canvas;
      this.ctx = canvas.getContext("2d");
      this.h = handlers;
      this.image = null;
      this.zoom = 1;
      this.pan = [0, 0];
      this._press = null;
      this._raf = 0;
      new ResizeObserver(() => this._resize()).observe(canvas);
      canvas.addEventListener("wheel", (e) => this._wheel(e), {passive: false});
      canvas.addEventListener("pointerdown", (e) => this._down(e));
      canvas.addEventListener("pointermove", (e) => this._move(e));
      canvas.addEventListener("pointerup", (e) => this._up(e));
      canvas.addEventListener("contextmenu", (e) => e.preventDefault());
      this._resize();
    }

    setImage(img, fit = this.image === null) {
      this.image = img;
      if (fit) this.fit();
      this.redraw();
    }

    /** Fit the whole image into the canvas. */
    fit() {
      if (!this.image) return;
      const w = this.canvas.clientWidth, h = this.canvas.clientHeight;
      this.zoom = Math.min(w / this.image.width, h / this.image.height);
      this.pan = [(w - this.image.width * this.zoom) / 2, (h - this.image.height * this.zoom) / 2];
      this.redraw();
    }

    /** Zoom by factor about screen point (sx, sy) (default: the centre). */
    zoomAt(factor, sx, sy) {
      if (sx === undefined) { sx = this.canvas.clientWidth / 2; sy = this.canvas.clientHeight / 2; }
      const z = Math.min(MAX_ZOOM, Math.max(MIN_ZOOM, this.zoom * factor));
      const [x, y] = this.toImage(sx, sy);
      this.zoom = z;
      this.pan = [sx - (x + 0.5) * z, sy - (y + 0.5) * z];
      this.redraw();
    }

    /** Centre image point (x, y) in the canvas, at zoom z (default: keep). */
    centreOn(x, y, z) {
      if (z !== undefined) this.zoom = Math.min(MAX_ZOOM, Math.max(MIN_ZOOM, z));
      this.pan = [this.canvas.clientWidth / 2 - (x + 0.5) * this.zoom,
                  this.canvas.clientHeight / 2 - (y + 0.5) * this.zoom];
      this.redraw();
    }

    toScreen(x, y) { return [(x + 0.5) * this.zoom + this.pan[0], (y + 0.5) * this.zoom + this.pan[1]]; }
    toImage(sx, sy) { return [(sx - this.pan[0]) / this.zoom - 0.5, (sy - this.pan[1]) / this.zoom - 0.5]; }
    /** Screen point of a pointer event. */
    eventPoint(e) {
      const r = this.canvas.getBoundingClientRect();
      return [e.clientX - r.left, e.clientY - r.top];
    }

    redraw() {
      if (this._raf) return;
      this._raf = requestAnimationFrame(() => { this._raf = 0; this.drawNow(); });
    }

    drawNow() {
      const ctx = this.ctx, dpr = window.devicePixelRatio || 1;
      ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
      ctx.fillStyle = "#1b1d21";
      ctx.fillRect(0, 0, this.canvas.clientWidth, this.canvas.clientHeight);
      if (this.image) {
        ctx.imageSmoothingEnabled = this.zoom < PIXELATED_ZOOM;
        ctx.drawImage(this.image, this.pan[0], this.pan[1],
                      this.image.width * this.zoom, this.image.height * this.zoom);
      }
      if (this.h.draw) this.h.draw(ctx, this);
      this.canvas.dataset.drawn = String((+this.canvas.dataset.drawn || 0) + 1);
    }

    _resize() {
      const dpr = window.devicePixelRatio || 1;
      const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr));
      const h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
      if (this.canvas.width !== w || this.canvas.height !== h) {
        this.canvas.width = w; this.canvas.height = h;
      }
      this.drawNow();
    }

    _wheel(e) {
      e.preventDefault();
      const [sx, sy] = this.eventPoint(e);
      this.zoomAt(Math.pow(WHEEL_STEP, -e.deltaY), sx, sy);
    }

    _down(e) {
      const s = this.eventPoint(e), pt = this.toImage(s[0], s[1]);
      this.canvas.setPointerCapture(e.pointerId);
      const panning = e.button === 1 || e.button === 2 || (e.button === 0 && e.shiftKey);
      let mode = panning ? "pan" : "press";
      if (!panning && this.h.down && this.h.down(pt, e)) mode = "drag";
      this._press = {mode, start: s, pan0: this.pan.slice(), moved: false};
    }

    _move(e) {
      const s = this.eventPoint(e), pt = this.toImage(s[0], s[1]);
      if (this.h.hover) this.h.hover(pt, e);
      const p = this._press;
      if (!p) return;
      if (Math.hypot(s[0] - p.start[0], s[1] - p.start[1]) > DRAG_THRESHOLD_PX) p.moved = true;
      if (p.mode === "pan") {
        this.pan = [p.pan0[0] + s[0] - p.start[0], p.pan0[1] + s[1] - p.start[1]];
        this.redraw();
      } else if (p.mode === "drag" && this.h.move) {
        this.h.move(pt, e);
      }
    }

    _up(e) {
      const p = this._press;
      this._press = null;
      if (!p) return;
      const s = this.eventPoint(e), pt = this.toImage(s[0], s[1]);
      if (p.mode === "drag") { if (this.h.up) this.h.up(pt, e, p.moved); }
      else if (p.mode === "press" && !p.moved && this.h.click) this.h.click(pt, e);
    }
  }

  // ---------------------------------------------------------------------- keyboard, status
  /** Keyboard shortcuts: map of key (KeyboardEvent.key, letters lower case; "Ctrl+" prefix for
   *  Ctrl/Cmd, "Ctrl+Shift+" with Shift too) to a function; ignored while typing in a field. */
  function shortcuts(map) {
    document.addEventListener("keydown", (e) => {
      const t = e.target;
      if (t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA")) return;
      const ctrl = e.ctrlKey || e.metaKey;
      const key = (ctrl ? "Ctrl+" : "") + (ctrl && e.shiftKey ? "Shift+" : "") +
                  (e.key.length === 1 ? e.key.toLowerCase() : e.key);
      const f = map[key];
      if (f) { e.preventDefault(); f(e); }
    });
  }

  /** Show a one-line message in #status (kind: "info", "ok", "warn", "error"). */
  function status(message, kind = "info") {
    const el = document.getElementById("status");
    if (!el) return;
    el.textContent = message;
    el.className = `status ${kind}`;
  }

  /** Element helper: el("div", {class: "x", onclick: f}, child, "text"). */
  function el(tag, attrs = {}, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
      else if (k === "class") e.className = v;
      else if (k === "dataset") Object.assign(e.dataset, v);
      else if (k === "style") e.style.cssText = v;        // CSSOM: allowed by the page's CSP
      else if (v !== undefined && v !== null && v !== false) e.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children) if (c !== null && c !== undefined) e.append(c);
    return e;
  }

  return {api, loadImage, Viewer, shortcuts, status, el};
})();
