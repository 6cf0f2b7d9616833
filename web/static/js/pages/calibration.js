// Calibration editor: click image points on the frame, pair them with court-template world points (or
// typed ones), drag to adjust, and re-solve on the server after every change (per-point error, RMS,
// warnings, and the projected court lines / axes / rim drawn back over the frame).
import { ApiError, el, fmt, loadImage, pageData, releaseImage, sendJSON, toast } from "../api.js";
import { circlePath, crosshairPath, cssScale, drawFrame, drawPolyline, drawZoom, imagePoint } from "../canvas.js";
import { calibrationPage, calibrationUrl, calibrationsUrl, frameUrl, gyroflowUrl, jobPage, jobsUrl, solveUrl } from "../urls.js";

const FT = 0.3048;
const LOUPE_ZOOM = 6;
const HIT_CSS_PX = 10;
const HIT_CSS_PX_ARMED = 3;

/** Wire up the page (called once by the page's module entry). */
export function init() {
  const data = pageData();
  const video = data.video;
  const canvas = document.getElementById("frame-canvas");
  const ctx = canvas.getContext("2d");
  const loupe = document.getElementById("loupe");
  const lctx = loupe.getContext("2d");
  const slider = document.getElementById("frame-slider");
  const frameOut = document.getElementById("frame-out");
  const cursorOut = document.getElementById("cursor-out");
  const tbody = document.querySelector("#points-table tbody");
  const templateSelect = document.getElementById("template-select");
  const presetSelect = document.getElementById("preset-select");
  const intrForm = document.getElementById("intrinsics");
  const statusEl = document.getElementById("solve-status");
  const showOverlay = document.getElementById("show-overlay");

  const templates = Object.fromEntries(data.templates.map((t) => [t.id, t]));
  const savedSize = data.calibration ? data.calibration.data.image_size : null;
  const W = video ? video.width : savedSize ? savedSize[0] : 1920;
  const H = video ? video.height : savedSize ? savedSize[1] : 1080;
  canvas.width = W;
  canvas.height = H;
  const lw = cssScale(canvas, W); // CSS pixels -> canvas pixels

  const state = {
    templateId: "fiba",
    points: [], // {name, world:[x,y,z], image:[u,v]|null, custom, hint}
    armed: -1,
    drag: -1,
    solve: null, // last good solve response
    seq: 0,
    image: null,
    hover: null,
  };

  // ---------------------------------------------------------------- templates and points

  for (const t of data.templates) templateSelect.append(el("option", { value: t.id }, t.label));

  function setTemplate(id, keep = true) {
    const t = templates[id];
    state.templateId = id;
    templateSelect.value = id;
    document.getElementById("template-notes").textContent = t.notes || "";
    const old = keep ? state.points : [];
    const pts = t.points.map((p) => ({ name: p.name, world: p.world.slice(), image: null, custom: false, hint: p.hint }));
    for (const o of old) {
      if (!o.image && !o.custom) continue;
      const same = pts.find((p) => p.name === o.name && p.world.every((v, i) => Math.abs(v - o.world[i]) < 1e-6));
      if (same) same.image = o.image;
      else pts.push({ ...o, custom: true });
    }
    state.points = pts;
    state.armed = pts.findIndex((p) => !p.image);
    renderTable();
    scheduleSolve();
  }

  function bestTemplateFor(points) {
    let best = "fiba", score = -1;
    for (const t of data.templates) {
      const s = points.filter((p) => t.points.some((q) => q.name === p.name)).length;
      if (s > score) { best = t.id; score = s; }
    }
    return best;
  }

  function errClass(e) { return e === null || e === undefined ? "" : e < 1.5 ? "err-good" : e < 4 ? "err-warn" : "err-bad"; }

  function renderTable() {
    const errs = new Map();
    if (state.solve) for (const p of state.solve.points) errs.set(p.name, p);
    tbody.replaceChildren();
    state.points.forEach((p, i) => {
      const tr = el("tr", { "data-name": p.name, class: [p.image ? "placed" : "", i === state.armed ? "armed" : ""].join(" ").trim() });
      const e = errs.get(p.name);
      if (e && e.inlier === false) tr.classList.add("outlier");
      const pick = el("button", { type: "button", class: "pick", title: p.hint || "", "aria-pressed": i === state.armed ? "true" : "false" }, `${i + 1}. ${p.name}`);
      pick.addEventListener("click", () => { state.armed = i; renderTable(); redraw(); canvas.focus(); });
      const tdName = el("td");
      tdName.append(pick);
      const world = el("td", { class: "small" }, p.world.map((v) => v.toFixed(3)).join(", "));
      const pix = el("td", { class: "small pixel" }, p.image ? `${p.image[0].toFixed(1)}, ${p.image[1].toFixed(1)}` : "–");
      const err = el("td", { class: `small err ${errClass(e?.error_px)}` }, e && p.image ? `${fmt(e.error_px, 2)} px${e.inlier === false ? " (outlier)" : ""}` : "");
      const actions = el("td");
      if (p.image || p.custom) {
        const del = el("button", { type: "button", class: "delete", "aria-label": `Delete ${p.name}` }, "×");
        del.addEventListener("click", () => deletePoint(i));
        actions.append(del);
      }
      tr.append(tdName, world, pix, err, actions);
      tbody.append(tr);
    });
  }

  function deletePoint(i) {
    const p = state.points[i];
    if (p.custom) state.points.splice(i, 1); else p.image = null;
    state.armed = i < state.points.length ? i : state.points.findIndex((q) => !q.image);
    renderTable();
    scheduleSolve();
  }

  function placeArmed(u, v) {
    if (state.armed < 0) { toast("Select a point in the list first."); return; }
    state.points[state.armed].image = [u, v];
    const next = state.points.findIndex((p, j) => !p.image && j > state.armed);
    state.armed = next >= 0 ? next : state.points.findIndex((p) => !p.image);
    renderTable();
    scheduleSolve();
  }

  document.getElementById("custom-point").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const fd = new FormData(ev.target);
    const k = fd.get("unit") === "ft" ? FT : 1;
    const name = String(fd.get("name")).trim();
    if (!name) return;
    if (state.points.some((p) => p.name === name)) { toast("A point with that name exists."); return; }
    const world = ["x", "y", "z"].map((a) => Number(fd.get(a)) * k);
    if (world.some((v) => !Number.isFinite(v))) { toast("World coordinates must be numbers."); return; }
    state.points.push({ name, world, image: null, custom: true, hint: "typed point" });
    state.armed = state.points.length - 1;
    ev.target.reset();
    renderTable();
    canvas.focus();
  });

  templateSelect.addEventListener("change", () => setTemplate(templateSelect.value));

  // ---------------------------------------------------------------- intrinsics

  for (const p of data.presets) presetSelect.append(el("option", { value: p.id }, p.label + (p.scaled ? " (scaled to this clip)" : "")));

  // How well the focal length is known, when the numbers came from a preset, a Gyroflow profile or a
  // saved calibration (typed numbers: the engine's default for given values). Sent with the intrinsics.
  let lensPrior = null;

  function setIntrinsics(intr, note = "") {
    lensPrior = intr.fx_sigma_rel != null ? { fx_sigma_rel: Number(intr.fx_sigma_rel), fx_source: intr.fx_source || null } : null;
    intrForm.elements.model.value = intr.model || "pinhole";
    for (const k of ["fx", "fy", "cx", "cy"]) intrForm.elements[k].value = Number(intr[k]).toFixed(3).replace(/\.?0+$/, "");
    intrForm.elements.dist.value = (intr.dist || []).join(", ");
    document.getElementById("lens-note").textContent = note;
  }

  function readIntrinsics() {
    const f = intrForm.elements;
    const dist = String(f.dist.value).split(/[\s,;]+/).filter(Boolean).map(Number);
    const intr = { model: f.model.value, fx: Number(f.fx.value), fy: Number(f.fy.value), cx: Number(f.cx.value), cy: Number(f.cy.value) };
    intr.dist = dist.length ? dist : (intr.model === "fisheye" ? [0, 0, 0, 0] : [0, 0, 0, 0, 0]);
    if (lensPrior) {
      intr.fx_sigma_rel = lensPrior.fx_sigma_rel;
      if (lensPrior.fx_source) intr.fx_source = lensPrior.fx_source;
    }
    return intr;
  }

  presetSelect.addEventListener("change", () => {
    const p = data.presets.find((q) => q.id === presetSelect.value);
    if (!p) return;
    const mismatch = p.intrinsics.image_size[0] !== W || p.intrinsics.image_size[1] !== H;
    setIntrinsics(p.intrinsics, mismatch ? `Preset is for ${p.intrinsics.image_size.join("x")}, the clip is ${W}x${H}: check the values.` : "Preset values are approximate; a Gyroflow profile of your camera mode is better.");
    scheduleSolve();
  });
  intrForm.addEventListener("input", () => { presetSelect.value = ""; lensPrior = null; scheduleSolve(); });
  intrForm.addEventListener("submit", (ev) => ev.preventDefault());

  document.getElementById("gyroflow-file").addEventListener("change", async (ev) => {
    const file = ev.target.files[0];
    if (!file) return;
    try {
      const profile = JSON.parse(await file.text());
      const intr = await sendJSON("POST", gyroflowUrl(), { profile, width: W, height: H });
      presetSelect.value = "";
      setIntrinsics(intr, `Imported Gyroflow profile ${intr.name || file.name} (fisheye model).`);
      scheduleSolve();
    } catch (err) {
      toast(`Gyroflow import failed: ${err.message}`);
      document.getElementById("lens-note").textContent = `Gyroflow import failed: ${err.message}`;
    }
  });

  // ---------------------------------------------------------------- solve

  let solveTimer = 0;
  function scheduleSolve() { clearTimeout(solveTimer); solveTimer = setTimeout(solve, 120); redraw(); }

  function setStatus(text, cls) { statusEl.textContent = text; statusEl.className = `solve-status ${cls || ""}`; }

  async function solve() {
    const placed = state.points.filter((p) => p.image);
    const seq = ++state.seq;
    if (placed.length < 4) {
      state.solve = null;
      setStatus(`Place at least 4 points (${placed.length} placed).`, "");
      document.getElementById("rms-out").textContent = "–";
      document.getElementById("campos-out").textContent = "–";
      document.getElementById("warnings").replaceChildren();
      renderTable(); redraw();
      return;
    }
    const body = { image_size: [W, H], intrinsics: readIntrinsics(), template_id: state.templateId,
      points: placed.map((p) => ({ name: p.name, world: p.world, image: p.image })) };
    setStatus("solving…", "");
    let res;
    try {
      res = await sendJSON("POST", solveUrl(), body);
    } catch (err) {
      if (seq !== state.seq) return;
      state.solve = null;
      const msg = err instanceof ApiError && err.body && err.body.error ? err.body.error : err.message;
      setStatus(`Cannot solve: ${msg}`, "bad");
      document.getElementById("rms-out").textContent = "–";
      renderTable(); redraw();
      return;
    }
    if (seq !== state.seq) return; // a newer edit is being solved
    state.solve = res;
    const rms = res.reprojection_error_px;
    setStatus(`Solved with ${placed.length} points.`, rms <= 3 ? "ok" : "bad");
    document.getElementById("rms-out").textContent = `${rms.toFixed(2)} px`;
    const cp = res.camera_position_m;
    const sig = res.camera_position_sigma_m;
    document.getElementById("campos-out").textContent = `${cp.map((v) => v.toFixed(2)).join(", ")}${sig ? ` (± ${Math.max(...sig).toFixed(2)})` : ""}`;
    const ul = document.getElementById("warnings");
    ul.replaceChildren(...res.warnings.map((w) => el("li", {}, w)));
    renderTable();
    redraw();
  }

  // ---------------------------------------------------------------- drawing


  function redraw() {
    ctx.clearRect(0, 0, W, H);
    drawFrame(ctx, state.image, W, H);
    const s = state.solve;
    canvas.dataset.overlayLines = s && showOverlay.checked ? String(s.overlay.lines.length + s.overlay.rim.length) : "0";
    if (s && showOverlay.checked) {
      ctx.lineWidth = lw(1.5);
      ctx.strokeStyle = "rgba(0, 229, 255, 0.9)";
      for (const line of s.overlay.lines) drawPolyline(ctx, line);
      ctx.strokeStyle = "rgba(255, 145, 0, 0.95)";
      ctx.lineWidth = lw(2);
      for (const line of s.overlay.rim) drawPolyline(ctx, line);
      const axisColour = { x: "#ff1744", y: "#00e676", z: "#2979ff" };
      ctx.lineWidth = lw(3);
      for (const [axis, lines] of Object.entries(s.overlay.axes)) {
        ctx.strokeStyle = axisColour[axis];
        for (const line of lines) {
          drawPolyline(ctx, line);
          const end = line[line.length - 1];
          ctx.fillStyle = axisColour[axis];
          ctx.font = `${lw(14)}px sans-serif`;
          ctx.fillText(axis.toUpperCase(), end[0] + lw(4), end[1] - lw(4));
        }
      }
    }
    const errs = new Map((s ? s.points : []).map((p) => [p.name, p]));
    state.points.forEach((p, i) => {
      if (!p.image) return;
      const [u, v] = p.image;
      const e = errs.get(p.name);
      if (e && e.projected && showOverlay.checked) {
        // residual: from the click to where the solved camera puts the world point
        ctx.strokeStyle = "#ff1744";
        ctx.lineWidth = lw(1.5);
        drawPolyline(ctx, [[u, v], e.projected]);
        ctx.beginPath();
        circlePath(ctx, e.projected[0], e.projected[1], lw(3));
        ctx.stroke();
      }
      ctx.strokeStyle = i === state.armed ? "#ffd600" : "#fff";
      ctx.lineWidth = lw(2);
      ctx.beginPath();
      circlePath(ctx, u, v, lw(6));
      crosshairPath(ctx, u, v, lw(10));
      ctx.stroke();
      // Numbers keep the frame readable; the selected point also shows its name.
      const label = i === state.armed ? `${i + 1} ${p.name}` : String(i + 1);
      ctx.font = `bold ${lw(12)}px sans-serif`;
      ctx.lineWidth = lw(3);
      ctx.strokeStyle = "rgba(0, 0, 0, 0.8)";
      ctx.strokeText(label, u + lw(9), v - lw(7));
      ctx.fillStyle = i === state.armed ? "#ffd600" : "#fff";
      ctx.fillText(label, u + lw(9), v - lw(7));
    });
  }

  function drawLoupe(u, v) {
    // The loupe shows the bare frame (no overlay in the way) plus small marks for placed points.
    if (state.image) drawZoom(lctx, state.image, u, v, LOUPE_ZOOM, state.points.filter((p) => p.image).map((p) => p.image));
  }

  // ---------------------------------------------------------------- pointer and keyboard

  function hitTest(u, v) {
    const r = canvas.getBoundingClientRect();
    // While an unplaced point waits for its click, only a press right on a placed point grabs it, so
    // marks a few pixels apart (a circle crossing a line) can still be placed.
    const armedFree = state.armed >= 0 && !state.points[state.armed].image;
    const tol = ((armedFree ? HIT_CSS_PX_ARMED : HIT_CSS_PX) * W) / r.width;
    let best = -1, bestD = tol;
    state.points.forEach((p, i) => {
      if (!p.image) return;
      const d = Math.hypot(p.image[0] - u, p.image[1] - v);
      if (d <= bestD) { best = i; bestD = d; }
    });
    return best;
  }

  canvas.addEventListener("pointerdown", (ev) => {
    const [u, v] = imagePoint(canvas, W, H, ev);
    const hit = hitTest(u, v);
    if (hit >= 0) { // press on a placed point: select it and drag it
      state.drag = hit;
      state.armed = hit;
      state.dragMoved = false;
      canvas.setPointerCapture(ev.pointerId);
      renderTable(); redraw();
      return;
    }
    placeArmed(u, v);
  });
  canvas.addEventListener("pointermove", (ev) => {
    const [u, v] = imagePoint(canvas, W, H, ev);
    loupe.classList.add("show");
    // Keep the loupe away from the pointer: on the side of the frame the pointer is not on.
    loupe.classList.toggle("left", u > W / 2);
    cursorOut.textContent = `pixel u ${u.toFixed(1)}, v ${v.toFixed(1)}${state.armed >= 0 ? ` · click to place “${state.points[state.armed].name}”` : ""}`;
    if (state.drag >= 0) {
      state.points[state.drag].image = [u, v];
      state.dragMoved = true;
      redraw();
    }
    drawLoupe(u, v);
  });
  canvas.addEventListener("pointerup", () => {
    if (state.drag >= 0) {
      state.drag = -1;
      if (state.dragMoved) { renderTable(); scheduleSolve(); }
    }
  });
  canvas.addEventListener("pointerleave", () => { if (state.drag < 0) loupe.classList.remove("show"); });
  canvas.addEventListener("keydown", (ev) => {
    const p = state.points[state.armed];
    if (!p) return;
    if (ev.key === "Delete" || ev.key === "Backspace") { ev.preventDefault(); deletePoint(state.armed); return; }
    const step = ev.shiftKey ? 2 : 0.25;
    const d = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, -step], ArrowDown: [0, step] }[ev.key];
    if (!d) return;
    ev.preventDefault();
    if (!p.image) p.image = [W / 2, H / 2];
    p.image = [p.image[0] + d[0], p.image[1] + d[1]];
    renderTable();
    scheduleSolve();
  });
  showOverlay.addEventListener("change", redraw);
  window.addEventListener("resize", redraw);

  // ---------------------------------------------------------------- frames

  function loadFrame(n) {
    if (!video) return;
    loadImage(frameUrl(video.id, n)).then((img) => {
      releaseImage(state.image);
      state.image = img; canvas.dataset.frame = String(n); canvas.dataset.loaded = "1"; redraw();
    }).catch(() => toast(`Frame ${n} could not be loaded.`));
  }
  let frameTimer = 0;
  slider.addEventListener("input", () => {
    frameOut.textContent = slider.value;
    clearTimeout(frameTimer);
    frameTimer = setTimeout(() => loadFrame(Number(slider.value)), 80);
  });

  // ---------------------------------------------------------------- save

  document.getElementById("save-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const name = document.getElementById("cal-name").value.trim();
    const out = document.getElementById("save-status");
    const placed = state.points.filter((p) => p.image);
    if (placed.length < 4) { out.textContent = "Place at least 4 points before saving."; return; }
    const body = { name, image_size: [W, H], intrinsics: readIntrinsics(),
      points: placed.map((p) => ({ name: p.name, world: p.world, image: p.image })) };
    if (video) body.video_id = video.id;
    out.textContent = "saving…";
    try {
      const saved = data.calibration
        ? await sendJSON("PUT", calibrationUrl(data.calibration.id), body)
        : await sendJSON("POST", calibrationsUrl(), body);
      out.textContent = `Saved “${saved.name}” (${fmt(saved.reprojection_error_px, 2)} px).`;
      window.location.assign(calibrationPage(saved.id, video ? video.id : null));
    } catch (err) {
      out.textContent = `Not saved: ${err.message}`;
    }
  });

  const analyseBtn = document.getElementById("analyse-btn");
  if (analyseBtn) {
    analyseBtn.addEventListener("click", async () => {
      analyseBtn.disabled = true;
      try {
        const job = await sendJSON("POST", jobsUrl(), { video_id: video.id, calibration_id: data.calibration.id, options: {} });
        window.location.assign(jobPage(job.id));
      } catch (err) {
        analyseBtn.disabled = false;
        toast(`Could not start the analysis: ${err.message}`);
      }
    });
  }

  // ---------------------------------------------------------------- start

  /**
   * A calibration saved on an image of another size with this clip's aspect ratio (clicked on a 4K
   * still, filmed in 1080p): its pixels scaled to the clip as the engine scales them (OpenCV's pixel
   * centres, u' = (u + 0.5) s - 0.5, worker/pipeline/camera/calibration_file.py), else as saved.
   */
  function toClip(calData) {
    const size = calData.image_size;
    const same = { points: calData.points || [], intrinsics: calData.intrinsics, note: "From the saved calibration." };
    if (!size || (size[0] === W && size[1] === H)) return same;
    if (Math.abs(W / H - size[0] / size[1]) > 2e-3 * (size[0] / size[1])) {
      return { ...same, note: `Saved on a ${size[0]}x${size[1]} image; the clip is ${W}x${H} (another aspect ratio): click the points again on this clip.` };
    }
    const sx = W / size[0], sy = H / size[1];
    const px = (q) => [(q[0] + 0.5) * sx - 0.5, (q[1] + 0.5) * sy - 0.5];
    const intr = calData.intrinsics;
    return {
      points: same.points.map((q) => ({ ...q, image: px(q.image) })),
      intrinsics: { ...intr, fx: intr.fx * sx, fy: intr.fy * sy, cx: (intr.cx + 0.5) * sx - 0.5, cy: (intr.cy + 0.5) * sy - 0.5, image_size: [W, H] },
      note: `From the saved calibration, made on a ${size[0]}x${size[1]} image: points and lens scaled to this clip's ${W}x${H}.`,
    };
  }

  function restore() {
    const cal = data.calibration;
    if (cal) {
      const scaled = toClip(cal.data);
      const pts = scaled.points;
      setTemplate(bestTemplateFor(pts), false);
      for (const q of pts) {
        const p = state.points.find((x) => x.name === q.name && x.world.every((v, i) => Math.abs(v - q.world[i]) < 1e-6));
        if (p) p.image = q.image.slice();
        else state.points.push({ name: q.name, world: q.world.slice(), image: q.image.slice(), custom: true, hint: "" });
      }
      state.armed = state.points.findIndex((p) => !p.image);
      setIntrinsics(scaled.intrinsics, scaled.note);
      renderTable();
      scheduleSolve();
    } else {
      setTemplate("fiba", false);
      const fit = data.presets.find((p) => p.intrinsics.image_size[0] === W && p.intrinsics.image_size[1] === H && p.id.includes("gopro")) || data.presets[0];
      if (fit) { presetSelect.value = fit.id; setIntrinsics(fit.intrinsics, "Preset values are approximate; a Gyroflow profile of your camera mode is better."); }
    }
    loadFrame(0);
    redraw();
  }
  restore();
}
