// Shot review: server frames (frame-accurate), keyboard stepping, play at real speed or 1/4, a 2x/4x
// zoom that follows the ball with the overlays switchable off (to judge the release frame), the tracked
// observations and the fitted trajectory drawn over the frame, the shot's numbers with uncertainties,
// side and top views, and the coach's corrections (release frame, excluded detections) that re-fit the
// shot into a new version. A clip without a shot says why (stage, frames, the engine's numbers, what
// to do: GET /ui-api/jobs/{id}) and lets the coach fit one by hand from the ball clicked in 5 or more
// frames (POST /ui-api/jobs/{id}/shots/manual).
import { el, fmt, getJSON, loadImage, pageData, pollJob, releaseImage, sendJSON, toast } from "../api.js";
import { circlePath, crosshairPath, cssScale, drawFrame, drawPolyline, drawX, imagePoint } from "../canvas.js";
import { dots, extent, frame, polyline, svgEl } from "../plot.js";
import {
  calibrationPage, frameUrl, jobStatusUrl, manualShotUrl, refitUrl, reviewDataUrl, shotExcludedUrl,
} from "../urls.js";

/** Zoom factors the control offers, and the fewest clicked frames a fit by hand needs (app: MIN_CLICKS). */
const ZOOMS = [1, 2, 4];
const MIN_CLICKS = 5;
/** A drag shorter than this (image px) is a click: the ball's centre without its radius. */
const MIN_DRAG_PX = 1.5;

/** Wire up the page (called once by the page's module entry). */
export function init() {
  const boot = pageData();
  const jobId = boot.job_id;
  const canvas = document.getElementById("review-canvas");
  const ctx = canvas.getContext("2d");
  const scrubber = document.getElementById("scrubber");
  const frameLabel = document.getElementById("frame-label");
  const shotSelect = document.getElementById("shot-select");
  const versionSelect = document.getElementById("version-select");
  const playBtn = document.getElementById("play");
  const rateSel = document.getElementById("rate");

  const zoomSel = document.getElementById("zoom");
  const overlaysBox = document.getElementById("overlays");

  const S = {
    data: null, video: boot.video, n: 0, cache: new Map(), shown: null,
    shot: 0, version: 0, pendingRelease: null, pendingExcluded: new Set(),
    playing: false, playStart: 0, playFrom: 0, lastNumbers: null,
    job: null, zoom: 1, overlays: true, zoomCentre: null,
    clicks: new Map(), marking: false, manualRelease: null, drag: null,
  };
  const W = S.video ? S.video.width : 640;
  const H = S.video ? S.video.height : 360;
  const FPS = S.video ? S.video.fps : 30;
  const LAST = S.video ? Math.max(0, S.video.frame_count - 1) : 0;
  canvas.width = W;
  canvas.height = H;
  const lw = cssScale(canvas, W); // CSS pixels -> canvas pixels
  scrubber.max = String(LAST);

  // ---------------------------------------------------------------- frames

  function requestFrame(n) {
    let entry = S.cache.get(n);
    if (!entry) {
      entry = { img: null, ready: false };
      const e = entry;
      loadImage(frameUrl(S.video.id, n)).then((img) => {
        e.img = img; e.ready = true;
        if (n === S.n || S.playing) { S.shown = n; draw(); }
      }).catch(() => { S.cache.delete(n); });
      S.cache.set(n, entry);
      if (S.cache.size > 400) {
        const [oldest, old] = S.cache.entries().next().value;
        if (oldest !== S.shown) { releaseImage(old.img); S.cache.delete(oldest); }
      }
    }
    return entry;
  }

  function goTo(n) {
    if (!S.video) return;
    S.n = Math.max(0, Math.min(LAST, Math.round(n)));
    scrubber.value = String(S.n);
    const t = S.n / FPS;
    frameLabel.textContent = `${S.n} (${t.toFixed(3)} s)`;
    canvas.dataset.frame = String(S.n);
    const entry = requestFrame(S.n);
    if (entry.ready) { S.shown = S.n; draw(); }
    for (let k = 1; k <= 3; k++) if (S.n + k <= LAST) requestFrame(S.n + k);
    updateExcludeButton();
  }

  // ---------------------------------------------------------------- data

  function current() {
    const shot = S.data && S.data.shots[S.shot];
    return shot ? shot.versions[S.version] : null;
  }


  // ---------------------------------------------------------------- view: zoom and overlays

  /** Where the zoom looks: a point the coach clicked, else the ball in this frame (clicked or tracked),
   *  else the release, else the clicks' latest, else the middle of the frame. Image pixels. */
  function focus() {
    if (S.zoomCentre) return S.zoomCentre;
    const click = S.clicks.get(S.n);
    if (click) return [click.u, click.v];
    const v = current();
    const obs = v && v.observations.find((o) => o.frame === S.n);
    if (obs) return [obs.u, obs.v];
    const m = v && v.release_marker;
    if (m && (m.observed_uv || m.fitted_uv)) return m.observed_uv || m.fitted_uv;
    if (S.clicks.size) {
      const near = [...S.clicks.values()].sort((a, b) => Math.abs(a.frame - S.n) - Math.abs(b.frame - S.n))[0];
      return [near.u, near.v];
    }
    return [(W - 1) / 2, (H - 1) / 2];
  }

  /** The image pixel at the canvas's top-left corner and the zoom: the view is W/zoom x H/zoom image px. */
  function view() {
    const z = S.zoom;
    if (z === 1) return { x0: 0, y0: 0, z };
    const [u, v] = focus();
    const w = W / z, h = H / z;
    return { x0: Math.max(0, Math.min(W - w, u + 0.5 - w / 2)), y0: Math.max(0, Math.min(H - h, v + 0.5 - h / 2)), z };
  }

  /** Pointer position in image pixels (OpenCV convention), through the zoom. */
  function toImage(ev) {
    const [cu, cv] = imagePoint(canvas, W, H, ev); // canvas pixels, pixel centres at integers
    const { x0, y0, z } = view();
    return [x0 + (cu + 0.5) / z - 0.5, y0 + (cv + 0.5) / z - 0.5];
  }

  function setZoom(z) {
    S.zoom = ZOOMS.includes(z) ? z : 1;
    S.zoomCentre = null;
    zoomSel.value = String(S.zoom);
    canvas.classList.toggle("zoomed", S.zoom > 1);
    draw();
  }
  function setOverlays(on) {
    S.overlays = on;
    overlaysBox.checked = on;
    draw();
  }
  zoomSel.addEventListener("change", () => setZoom(Number(zoomSel.value)));
  overlaysBox.addEventListener("change", () => setOverlays(overlaysBox.checked));

  // ---------------------------------------------------------------- drawing

  function draw() {
    const entry = S.shown !== null ? S.cache.get(S.shown) : null;
    const vw = view();
    const z = vw.z;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#000";
    ctx.fillRect(0, 0, W, H);
    // Zoomed, each image pixel is a block (no smoothing): the release is judged on the pixels themselves.
    ctx.imageSmoothingEnabled = z === 1;
    ctx.setTransform(z, 0, 0, z, -vw.x0 * z, -vw.y0 * z);
    drawFrame(ctx, entry && entry.ready ? entry.img : null, W, H);
    canvas.dataset.view = `${vw.x0},${vw.y0},${z}`;
    canvas.dataset.zoom = String(z);
    canvas.dataset.overlays = S.overlays ? "on" : "off";
    canvas.dataset.shownFrame = String(entry && entry.ready ? S.shown : -1);
    if (S.overlays) drawOverlays((px) => lw(px) / z);
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    if (S.overlays && S.manualRelease !== null && S.manualRelease === S.n) {
      ctx.fillStyle = "#ffd600";
      ctx.font = `bold ${lw(14)}px sans-serif`;
      ctx.fillText(`release for the fit by hand (frame ${S.n})`, lw(8), lw(20));
    }
  }

  /** Everything drawn over the frame; ``L`` turns CSS pixels into image pixels at this zoom. */
  function drawOverlays(L) {
    drawClicks(L);
    const v = current();
    if (!v) return;
    const excluded = S.pendingExcluded;
    // observations: detected filled green, joined (the ball found again later, fitted by its centre)
    // filled cyan, predicted dashed orange, excluded red cross
    for (const o of v.observations) {
      if (excluded.has(o.frame)) {
        ctx.strokeStyle = "#d50000"; ctx.lineWidth = L(2); ctx.setLineDash([]);
        drawX(ctx, o.u, o.v, L(4));
      } else if (o.source === "predicted") {
        ctx.strokeStyle = "#ff9100"; ctx.lineWidth = L(1.5); ctx.setLineDash([L(3), L(2)]);
        ctx.beginPath(); circlePath(ctx, o.u, o.v, L(3.5)); ctx.stroke(); ctx.setLineDash([]);
      } else {
        ctx.fillStyle = o.clicked ? "#2979ff" : o.joined ? "#00b8d4" : "#00c853";
        ctx.beginPath(); circlePath(ctx, o.u, o.v, L(2.5)); ctx.fill();
      }
    }
    // fitted trajectory, projected server-side with the calibration
    const traj = v.trajectory_uv.filter((p) => p.uv);
    ctx.strokeStyle = "#e040fb";
    ctx.lineWidth = L(1.5);
    drawPolyline(ctx, traj.map((p) => p.uv));
    // the ball in this frame, with its measured radius
    const here = v.observations.find((o) => o.frame === S.n);
    if (here) {
      ctx.strokeStyle = here.source === "predicted" ? "#ff9100" : "#00c853";
      ctx.lineWidth = L(1.5);
      ctx.setLineDash(here.source === "predicted" ? [L(4), L(3)] : []);
      ctx.beginPath(); circlePath(ctx, here.u, here.v, here.radius_px || L(8)); ctx.stroke();
      ctx.setLineDash([]);
    }
    // the shooting wrist in this frame, when pose ran
    const wrist = (v.wrist || []).find((w) => w.frame === S.n);
    if (wrist) {
      ctx.strokeStyle = "#00e5ff";
      ctx.lineWidth = L(2);
      ctx.beginPath(); ctx.rect(wrist.u + 0.5 - L(5), wrist.v + 0.5 - L(5), L(10), L(10)); ctx.stroke();
      ctx.fillStyle = "#00e5ff";
      ctx.font = `${L(12)}px sans-serif`;
      ctx.fillText("wrist", wrist.u + L(8), wrist.v + L(14));
    }
    // release: ball centre and radius on the release frame (pending choice when the coach moved it)
    const relFrame = S.pendingRelease ?? v.numbers.release_frame;
    const m = v.release_marker;
    if (relFrame !== null && relFrame !== undefined) {
      const obs = v.observations.find((o) => o.frame === relFrame);
      const uv = obs ? [obs.u, obs.v] : (m && m.fitted_uv);
      const r = (obs && obs.radius_px) || (m && m.fitted_radius_px) || 10;
      if (uv) {
        const onFrame = S.n === relFrame;
        ctx.strokeStyle = "#ffd600";
        ctx.lineWidth = L(onFrame ? 3 : 1.5);
        ctx.beginPath(); circlePath(ctx, uv[0], uv[1], onFrame ? r : L(6)); ctx.stroke();
        if (onFrame) {
          ctx.beginPath();
          crosshairPath(ctx, uv[0], uv[1], L(6));
          ctx.stroke();
          ctx.fillStyle = "#ffd600";
          ctx.font = `bold ${L(14)}px sans-serif`;
          ctx.fillText(`release (frame ${relFrame}, r ${fmt(r, 1)} px)`, uv[0] + r + L(6), uv[1]);
        }
      }
    }
  }

  /** The coach's clicks for a fit by hand: blue dots, the one on this frame ringed (with its radius). */
  function drawClicks(L) {
    const drag = S.drag && S.drag.frame === S.n ? S.drag : null;
    for (const c of S.clicks.values()) {
      if (drag && c.frame === drag.frame) continue;
      ctx.fillStyle = "#2979ff";
      ctx.beginPath(); circlePath(ctx, c.u, c.v, L(c.frame === S.n ? 2 : 2.5)); ctx.fill();
    }
    const c = drag || S.clicks.get(S.n);
    if (c) {
      ctx.strokeStyle = "#2979ff";
      ctx.lineWidth = L(1.5);
      ctx.beginPath(); circlePath(ctx, c.u, c.v, c.radius_px || L(7)); ctx.stroke();
      ctx.beginPath(); crosshairPath(ctx, c.u, c.v, L(4)); ctx.stroke();
    }
  }

  function outcomeText(o) {
    if (!o) return "– (not decided: analysed before make/miss existed)";
    const kind = o.kind ? ` (${o.kind})` : "";
    const conf = o.result === "unknown" ? "" : `, confidence ${fmt(o.confidence, 2)}`;
    return `${o.result}${kind}${conf}: ${o.reason || ""}`;
  }

  function rimText(r) {
    if (!r) return "– (the flight does not cross the rim plane, or no rim in the calibration)";
    const u = r.uncertainty || {};
    const pmv = (val, unc) => `${fmt(val, 2)}${unc !== undefined && unc !== null ? ` ± ${fmt(unc, 2)}` : ""}`;
    return `${pmv(r.depth_m, u.depth_m)} m from the rim centre along the shot, ${pmv(r.left_right_m, u.left_right_m)} m across`;
  }

  function numberRows(v) {
    const n = v.numbers, u = n.uncertainty || {}, f = n.fit || {};
    // Small uncertainties get one more decimal so "± 0.0" never hides a real, small figure.
    const pm = (val, unc, d, unit) => {
      const has = unc !== null && unc !== undefined;
      const dd = has && unc > 0 && unc < 0.5 * 10 ** -d ? d + 1 : d;
      return `${fmt(val, dd)}${has ? ` ± ${fmt(unc, dd)}` : ""} ${unit}`;
    };
    const pos = n.release_position_m;
    const punc = u.position_m || [];
    return [
      ["speed", "Release speed", pm(n.speed_mps, u.speed_mps, 2, "m/s")],
      ["elevation", "Elevation angle", pm(n.elevation_deg, u.elevation_deg, 1, "deg")],
      ["azimuth", "Azimuth", pm(n.azimuth_deg, u.azimuth_deg, 1, "deg")],
      ["height", "Release height", pm(n.release_height_m, punc[1], 2, "m")],
      ["position", "Release position X, Y, Z", pos ? `${pos.map((q) => fmt(q, 2)).join(", ")} m` : "–"],
      ["release", "Release frame / time", `${n.release_frame ?? "–"} / ${fmt(n.release_time_s, 3)} s`],
      ["release-method", "Release found by", `${n.release_method || "–"}${n.release_confidence !== undefined && n.release_confidence !== null ? ` (confidence ${fmt(n.release_confidence, 2)})` : ""}`],
      ["entry", "Entry angle at the rim", n.entry_angle_deg === null || n.entry_angle_deg === undefined ? "– (no rim in the calibration)" : `${fmt(n.entry_angle_deg, 1)} deg`],
      ["outcome", "Make or miss", outcomeText(n.outcome)],
      ["at-rim", "At the rim: depth / left-right", rimText(n.rim)],
      ["apex", "Apex height", n.apex_height_m === null || n.apex_height_m === undefined ? "–" : `${fmt(n.apex_height_m, 2)} m`],
      ["fit", "Fit", `${f.method || "–"}, residual ${fmt(f.rmse_px, 2)} px, ${f.n_points ?? "–"} points`],
    ];
  }

  function renderNumbers() {
    const v = current();
    const tbody = document.querySelector("#numbers tbody");
    tbody.replaceChildren();
    if (!v) { tbody.append(el("tr", {}, "No shot in this clip.")); return; }
    const before = S.lastNumbers;
    const now = {};
    for (const [key, label, text] of numberRows(v)) {
      const td = el("td", { id: `num-${key}` }, text);
      if (before && before[key] !== undefined && before[key] !== text) td.classList.add("changed");
      now[key] = text;
      const tr = el("tr");
      tr.append(el("th", { scope: "row" }, label), td);
      tbody.append(tr);
    }
    S.lastNumbers = now;
    const note = document.getElementById("version-note");
    const c = v.correction;
    const clicked = v.observations.filter((o) => o.clicked).length;
    note.textContent = v.version === 1 && clicked ? `Version 1: fitted by hand from ${clicked} clicked ball centres${c && c.release_frame !== null && c.release_frame !== undefined ? `, release frame ${c.release_frame}` : ""}.` :
      v.version === 1 ? "Version 1: as analysed." :
      `Version ${v.version}: re-fit by the coach${c && c.release_frame !== null && c.release_frame !== undefined ? `, release frame ${c.release_frame}` : ""}${c && c.excluded_frames && c.excluded_frames.length ? `, excluded ${c.excluded_frames.join(", ")}` : ""}. Earlier versions are kept.`;
    const ul = document.getElementById("warnings");
    ul.replaceChildren(...[...(S.data.warnings || []), ...(v.warnings || [])].map((w) => el("li", {}, w)));
  }

  const excludedBox = document.getElementById("shot-excluded");
  function latestOfShot() {
    const shot = S.data && S.data.shots[S.shot];
    return shot ? shot.versions[shot.versions.length - 1] : null;
  }
  excludedBox.addEventListener("change", async () => {
    const latest = latestOfShot();
    if (!latest) return;
    try {
      const res = await sendJSON("POST", shotExcludedUrl(latest.shot_id, excludedBox.checked), {});
      latest.excluded = res.excluded;
      toast(res.excluded ? "This shot is left out of session summaries." : "This shot counts in session summaries again.");
    } catch (err) {
      excludedBox.checked = !excludedBox.checked;
      toast(`Not changed: ${err.message}`);
    }
  });

  function renderPending() {
    const v = current();
    document.getElementById("pending-release").textContent = S.pendingRelease ?? (v ? v.numbers.release_frame : "–");
    document.getElementById("pending-excluded").textContent = S.pendingExcluded.size ? [...S.pendingExcluded].sort((a, b) => a - b).join(", ") : "none";
    updateExcludeButton();
  }

  function updateExcludeButton() {
    const b = document.getElementById("toggle-exclude");
    const on = S.pendingExcluded.has(S.n);
    b.setAttribute("aria-pressed", on ? "true" : "false");
    b.textContent = on ? "Include this detection again (X)" : "Exclude this detection (X)";
  }

  // ---------------------------------------------------------------- plots

  function plotViews() {
    const v = current();
    const side = document.getElementById("side-view");
    const top = document.getElementById("top-view");
    if (!v || !v.trajectory_world.length) { side.replaceChildren(); top.replaceChildren(); return; }
    const P = v.trajectory_world;
    const rim = S.data.rim, board = S.data.board;
    const xs = P.map((p) => p[0]), ys = P.map((p) => p[1]), zs = P.map((p) => p[2]);
    if (rim) { xs.push(rim.center_m[0] + 0.3, rim.center_m[0] - 0.3); ys.push(rim.center_m[1]); zs.push(rim.center_m[2] + 0.3, rim.center_m[2] - 0.3); }
    if (board) for (const c of board) { xs.push(c[0]); ys.push(c[1]); zs.push(c[2]); }
    ys.push(0);
    const rel = v.numbers.release_position_m;

    const a = frame(side, { xDomain: extent(xs, 0.08), yDomain: extent(ys, 0.08), equal: true,
      xLabel: "X toward the basket (m)", yLabel: "height Y (m)" });
    a.g.append(svgEl("line", { x1: a.x(Math.min(...xs)), x2: a.x(Math.max(...xs)), y1: a.y(0), y2: a.y(0), class: "floor" }));
    polyline(a, P.map((p) => [p[0], p[1]]), "traj");
    if (rim) {
      const [rx, ry] = rim.center_m;
      a.g.append(svgEl("line", { x1: a.x(rx - rim.radius_m), x2: a.x(rx + rim.radius_m), y1: a.y(ry), y2: a.y(ry), class: "rim" }));
    }
    if (board) {
      const bx = board[0][0];
      a.g.append(svgEl("line", { x1: a.x(bx), x2: a.x(bx), y1: a.y(Math.min(...board.map((c) => c[1]))), y2: a.y(Math.max(...board.map((c) => c[1]))), class: "board" }));
    }
    if (rel) dots(a, [[rel[0], rel[1]]], "release", 6, ["release"]);

    const b = frame(top, { xDomain: extent(xs, 0.08), yDomain: extent(zs, 0.3), equal: true,
      xLabel: "X toward the basket (m)", yLabel: "Z, shooter's right (m)" });
    polyline(b, P.map((p) => [p[0], p[2]]), "traj");
    if (rim) {
      const [rx, , rz] = rim.center_m;
      const circ = [];
      for (let k = 0; k <= 36; k++) circ.push([rx + rim.radius_m * Math.cos((k * Math.PI) / 18), rz + rim.radius_m * Math.sin((k * Math.PI) / 18)]);
      polyline(b, circ, "rim");
    }
    if (board) {
      const bx = board[0][0];
      b.g.append(svgEl("line", { x1: b.x(bx), x2: b.x(bx), y1: b.y(Math.min(...board.map((c) => c[2]))), y2: b.y(Math.max(...board.map((c) => c[2]))), class: "board" }));
    }
    if (rel) dots(b, [[rel[0], rel[2]]], "release", 6, ["release"]);
  }

  // ---------------------------------------------------------------- selection

  function selectShot(i, versionIndex = null) {
    S.shot = i;
    const shot = S.data.shots[i];
    versionSelect.replaceChildren(...shot.versions.map((v, k) => el("option", { value: k }, v.version === 1 ? "v1 (original)" : `v${v.version} (re-fit)`)));
    selectVersion(versionIndex ?? shot.versions.length - 1);
  }

  function selectVersion(k) {
    S.version = k;
    versionSelect.value = String(k);
    const v = current();
    S.pendingRelease = null;
    S.pendingExcluded = new Set(v ? v.excluded_frames : []);
    const latest = latestOfShot();
    excludedBox.checked = Boolean(latest && latest.excluded);
    renderNumbers();
    renderPending();
    plotViews();
    draw();
  }

  shotSelect.addEventListener("change", () => { S.lastNumbers = null; selectShot(Number(shotSelect.value)); goToRelease(); });
  versionSelect.addEventListener("change", () => selectVersion(Number(versionSelect.value)));

  function goToRelease() { const v = current(); if (v && v.numbers.release_frame !== null) goTo(v.numbers.release_frame); }

  // ---------------------------------------------------------------- corrections

  function setRelease() {
    if (S.marking || !current()) { setManualRelease(); return; }
    S.pendingRelease = S.n;
    renderPending(); draw();
    toast(`Release set to frame ${S.n}: press Re-fit.`);
  }
  function toggleExclude() {
    const v = current();
    if (!v) return;
    if (!v.observations.some((o) => o.frame === S.n)) { toast("No detection in this frame."); return; }
    if (S.pendingExcluded.has(S.n)) S.pendingExcluded.delete(S.n); else S.pendingExcluded.add(S.n);
    renderPending(); draw();
  }

  async function refit() {
    const v = current();
    const out = document.getElementById("refit-status");
    if (!v) { out.textContent = "No shot to re-fit: fit one by hand below."; return; }
    const btn = document.getElementById("refit");
    btn.disabled = true;
    out.textContent = "re-fitting…";
    try {
      const res = await sendJSON("POST", refitUrl(jobId, v.index), {
        version: v.version, release_frame: S.pendingRelease, excluded_frames: [...S.pendingExcluded] });
      await load();
      const shotIdx = S.data.shots.findIndex((s) => s.index === v.index);
      const k = S.data.shots[shotIdx].versions.findIndex((q) => q.version === res.version);
      shotSelect.value = String(shotIdx);
      selectShot(shotIdx, k);
      out.textContent = `Version ${res.version} stored: ${fmt(res.speed_mps, 2)} m/s, ${fmt(res.elevation_deg, 1)} deg.`;
    } catch (err) {
      out.textContent = `Re-fit failed: ${err.message}`;
    } finally {
      btn.disabled = false;
    }
  }

  document.getElementById("set-release").addEventListener("click", setRelease);
  document.getElementById("toggle-exclude").addEventListener("click", toggleExclude);
  document.getElementById("refit").addEventListener("click", refit);
  document.getElementById("goto-release").addEventListener("click", goToRelease);

  // ---------------------------------------------------------------- fit by hand

  const manualPanel = document.getElementById("manual-panel");
  const markBtn = document.getElementById("mark-toggle");
  const markStep = document.getElementById("mark-step");
  const manualFitBtn = document.getElementById("manual-fit");
  const manualStatus = document.getElementById("manual-status");

  function setMarking(on) {
    S.marking = on;
    markBtn.setAttribute("aria-pressed", on ? "true" : "false");
    markBtn.textContent = on ? "Stop marking (M)" : "Mark the ball (M)";
    canvas.classList.toggle("marking", on);
    canvas.dataset.marking = on ? "1" : "0";
    if (on) manualPanel.open = true;
  }
  markBtn.addEventListener("click", () => { setMarking(!S.marking); canvas.focus(); });

  function setManualRelease() {
    S.manualRelease = S.n;
    renderClicks(); draw();
    toast(`Release for the fit by hand: frame ${S.n}.`);
  }

  function renderClicks() {
    const tbody = document.querySelector("#clicks tbody");
    const list = [...S.clicks.values()].sort((a, b) => a.frame - b.frame);
    tbody.replaceChildren(...list.map((c) => {
      const tr = el("tr", { "data-frame": c.frame });
      const go = el("button", { type: "button", class: "linklike frame-link", "aria-label": `Go to frame ${c.frame}` }, String(c.frame));
      go.addEventListener("click", () => goTo(c.frame));
      const remove = el("button", { type: "button", class: "remove", "aria-label": `Remove the click on frame ${c.frame}` }, "×");
      remove.addEventListener("click", () => { S.clicks.delete(c.frame); renderClicks(); draw(); });
      const tdGo = el("td"); tdGo.append(go);
      const tdRm = el("td"); tdRm.append(remove);
      tr.append(tdGo, el("td", {}, `${fmt(c.u, 1)}, ${fmt(c.v, 1)}`), el("td", {}, c.radius_px ? `${fmt(c.radius_px, 1)} px` : "–"), tdRm);
      return tr;
    }));
    const n = list.length;
    const first = n ? list[0].frame : null;
    document.getElementById("manual-release").textContent = S.manualRelease !== null ? `frame ${S.manualRelease}`
      : first !== null ? `frame ${first} (the first click)` : "the first click";
    manualFitBtn.disabled = n < MIN_CLICKS;
    manualFitBtn.textContent = n < MIN_CLICKS ? `Fit the shot (click ${MIN_CLICKS - n} more frame${MIN_CLICKS - n === 1 ? "" : "s"})`
      : `Fit the shot from ${n} clicks`;
    canvas.dataset.clicks = String(n);
  }

  function finishClick(ev) {
    const d = S.drag;
    S.drag = null;
    if (!d) return;
    const [u, v] = toImage(ev);
    const r = Math.hypot(u - d.u, v - d.v);
    S.clicks.set(d.frame, { frame: d.frame, u: d.u, v: d.v, radius_px: r >= MIN_DRAG_PX ? r : null });
    renderClicks();
    const step = Number(markStep.value) || 1;
    if (d.frame + step <= LAST) goTo(d.frame + step); else draw();
  }

  canvas.addEventListener("pointerdown", (ev) => {
    if (ev.button !== 0) return;
    if (S.marking) {
      ev.preventDefault();
      const [u, v] = toImage(ev);
      S.drag = { frame: S.n, u, v, radius_px: null };
      canvas.setPointerCapture?.(ev.pointerId);
      draw();
    } else if (S.zoom > 1) {
      S.zoomCentre = toImage(ev); // look elsewhere at this zoom
      draw();
    }
  });
  canvas.addEventListener("pointermove", (ev) => {
    if (!S.drag) return;
    const [u, v] = toImage(ev);
    const r = Math.hypot(u - S.drag.u, v - S.drag.v);
    S.drag.radius_px = r >= MIN_DRAG_PX ? r : null;
    draw();
  });
  canvas.addEventListener("pointerup", finishClick);
  canvas.addEventListener("pointercancel", () => { S.drag = null; draw(); });

  document.getElementById("manual-clear").addEventListener("click", () => {
    S.clicks.clear(); S.manualRelease = null; renderClicks(); draw();
  });

  async function fitByHand() {
    const clicks = [...S.clicks.values()].sort((a, b) => a.frame - b.frame);
    if (clicks.length < MIN_CLICKS) return;
    manualFitBtn.disabled = true;
    manualStatus.textContent = "fitting…";
    try {
      const res = await sendJSON("POST", manualShotUrl(jobId), { clicks, release_frame: S.manualRelease });
      await load();
      const shotIdx = S.data.shots.findIndex((q) => q.index === res.index);
      S.clicks.clear(); S.manualRelease = null; setMarking(false); renderClicks();
      showShots(shotIdx);
      manualStatus.textContent = `Shot ${res.index + 1} fitted by hand: ${fmt(res.speed_mps, 2)} m/s, ${fmt(res.elevation_deg, 1)} deg (release frame ${res.release_frame}).`;
      toast("Shot fitted by hand.");
    } catch (err) {
      manualStatus.textContent = `Not fitted: ${err.message}`;
    } finally {
      renderClicks();
    }
  }
  manualFitBtn.addEventListener("click", fitByHand);

  // ---------------------------------------------------------------- no shot: why, and what to do

  const ACTIONS = {
    click: { label: "Click the ball", run: (r) => { if (r.frames) goTo(r.frames[0]); setMarking(true); canvas.focus(); } },
    release: { label: "Set the release frame", run: (r) => {
      if (r.frames) goTo(r.frames[0]);
      setMarking(true); canvas.focus();
      toast("Step to the first frame where the ball has left the hand and press R, then click the ball.");
    } },
  };

  function showNoShot(outcome) {
    const box = document.getElementById("no-shot");
    box.hidden = false;
    const o = outcome || { facts: {}, reasons: [] };
    const f = o.facts || {};
    const name = S.video ? `“${S.video.original_name}”` : "this clip";
    document.getElementById("no-shot-summary").textContent =
      `The analysis of ${name} found no shot. Below: at which stage and why, with the engine's numbers, and what you can do.`;
    // the facts behind it, as numbers
    const rows = [
      ["frames", "Frames analysed", f.frames === null || f.frames === undefined ? "–" : `${f.frames} (${fmt(f.duration_s, 2)} s)`],
      ["flights", "Candidate flights judged", String(f.flights ?? 0)],
      ["calibration", "Calibration RMS", f.calibration_rms_px === null || f.calibration_rms_px === undefined ? "–" : `${fmt(f.calibration_rms_px, 2)} px`],
      ["warnings", "Engine warnings", String(f.warnings ?? 0)],
    ];
    document.querySelector("#numbers tbody").replaceChildren(...rows.map(([key, label, text]) => {
      const tr = el("tr");
      tr.append(el("th", { scope: "row" }, label), el("td", { id: `num-${key}` }, text));
      return tr;
    }));
    const tbody = document.querySelector("#no-shot-reasons tbody");
    const reasons = o.reasons || [];
    tbody.replaceChildren(...reasons.map((r) => {
      const tr = el("tr", { class: `reason ${r.stage.replace(/\s+/g, "-")}` });
      const framesTd = el("td");
      if (r.frames) {
        const go = el("button", { type: "button", class: "linklike", "aria-label": `Go to frame ${r.frames[0]}` },
          r.frames[0] === r.frames[1] ? String(r.frames[0]) : `${r.frames[0]}-${r.frames[1]}`);
        go.addEventListener("click", () => goTo(r.frames[0]));
        framesTd.append(go);
      } else framesTd.textContent = "–";
      const what = el("td");
      what.append(el("p", { class: "reason-text" }, r.text));
      const acts = el("div", { class: "row gap" });
      for (const a of r.actions || []) {
        if (a === "recalibrate") {
          acts.append(el("a", { class: "button small-button", href: calibrationPage(boot.calibration_id, S.video && S.video.id) }, "Re-calibrate"));
        } else if (ACTIONS[a]) {
          const b = el("button", { type: "button", class: "small-button", "data-action": a }, ACTIONS[a].label);
          b.addEventListener("click", () => ACTIONS[a].run(r));
          acts.append(b);
        }
      }
      what.append(acts);
      tr.append(el("th", { scope: "row" }, r.stage), framesTd, what);
      return tr;
    }));
    if (!reasons.length) {
      const tr = el("tr");
      tr.append(el("td", { colspan: 3 }, "The engine gave no reason. Click the ball in 5 or more frames to fit the shot by hand."));
      tbody.append(tr);
    }
    for (const id of ["fix-panel", "shot-pickers", "shot-excluded-row"]) document.getElementById(id).hidden = true;
    document.getElementById("version-note").textContent = "";
    manualPanel.open = true;
  }

  /** Shots to review: the numbers, the corrections, the plots; ``want`` the shot to show. */
  function showShots(want) {
    document.getElementById("no-shot").hidden = true;
    for (const id of ["fix-panel", "shot-pickers", "shot-excluded-row"]) document.getElementById(id).hidden = false;
    canvas.dataset.shots = String(S.data.shots.length);
    selectShot(Math.max(0, want));
    shotSelect.value = String(Math.max(0, want));
    goToRelease();
  }

  // ---------------------------------------------------------------- playback and keys

  function tick(now) {
    if (!S.playing) return;
    const rate = Number(rateSel.value);
    const target = S.playFrom + Math.floor(((now - S.playStart) / 1000) * FPS * rate);
    if (target >= LAST) { goTo(LAST); stop(); return; }
    if (target !== S.n) goTo(target); // frames that arrive late are skipped, so time stays real
    requestAnimationFrame(tick);
  }
  function play() {
    if (S.n >= LAST) goTo(0);
    S.playing = true; S.playFrom = S.n; S.playStart = performance.now();
    playBtn.textContent = "Pause"; playBtn.setAttribute("aria-pressed", "true");
    requestAnimationFrame(tick);
  }
  function stop() { S.playing = false; playBtn.textContent = "Play"; playBtn.setAttribute("aria-pressed", "false"); }
  playBtn.addEventListener("click", () => (S.playing ? stop() : play()));
  rateSel.addEventListener("change", () => { if (S.playing) { stop(); play(); } });
  document.getElementById("prev").addEventListener("click", () => goTo(S.n - 1));
  document.getElementById("next").addEventListener("click", () => goTo(S.n + 1));
  document.getElementById("prev10").addEventListener("click", () => goTo(S.n - 10));
  document.getElementById("next10").addEventListener("click", () => goTo(S.n + 10));
  scrubber.addEventListener("input", () => goTo(Number(scrubber.value)));

  document.addEventListener("keydown", (ev) => {
    const t = ev.target;
    if (t && (t.tagName === "INPUT" && t.type !== "range" || t.tagName === "SELECT" || t.tagName === "TEXTAREA")) return;
    if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
    const step = ev.shiftKey ? 10 : 1;
    switch (ev.key) {
      case "ArrowRight": ev.preventDefault(); stop(); goTo(S.n + step); break;
      case "ArrowLeft": ev.preventDefault(); stop(); goTo(S.n - step); break;
      case "Home": ev.preventDefault(); goTo(0); break;
      case "End": ev.preventDefault(); goTo(LAST); break;
      case " ": if (t && t.tagName === "BUTTON") return; ev.preventDefault(); S.playing ? stop() : play(); break;
      case "r": case "R": setRelease(); break;
      case "x": case "X": toggleExclude(); break;
      case "z": case "Z": setZoom(ZOOMS[(ZOOMS.indexOf(S.zoom) + 1) % ZOOMS.length]); break;
      case "o": case "O": setOverlays(!S.overlays); break;
      case "m": case "M": setMarking(!S.marking); break;
      case "Delete": case "Backspace":
        if (S.marking && S.clicks.has(S.n)) { ev.preventDefault(); S.clicks.delete(S.n); renderClicks(); draw(); }
        break;
      default:
    }
  });
  window.addEventListener("resize", draw);

  // ---------------------------------------------------------------- start

  async function load() {
    S.data = await getJSON(reviewDataUrl(jobId));
    shotSelect.replaceChildren(...S.data.shots.map((s, i) => el("option", { value: i }, `Shot ${s.index + 1}`)));
    document.getElementById("job-state").textContent = S.data.job.state;
  }

  async function start() {
    const prog = document.getElementById("job-progress");
    let job = await getJSON(jobStatusUrl(jobId));
    if (job.state !== "succeeded") {
      prog.hidden = false;
      job = await pollJob(jobId, (j) => {
        prog.querySelector("progress").value = j.progress || 0;
        prog.querySelector(".stage").textContent = `${j.state}${j.stage ? `: ${j.stage}` : ""}`;
        document.getElementById("job-state").textContent = j.state;
      });
      prog.hidden = true;
      if (job.state !== "succeeded") {
        const e = document.getElementById("job-error");
        e.hidden = false;
        e.textContent = `The analysis of ${S.video ? `“${S.video.original_name}”` : "this clip"} ${job.state}: ${job.error || "no result"}`;
        document.getElementById("fix-panel").hidden = true;
        manualPanel.hidden = true;
        goTo(0);
        canvas.dataset.ready = "1";
        return;
      }
    }
    S.job = job;
    await load();
    renderClicks();
    canvas.dataset.shots = String(S.data.shots.length);
    if (!S.data.shots.length) {
      showNoShot(job.outcome);
      document.getElementById("warnings").replaceChildren(...(S.data.warnings || []).map((w) => el("li", {}, w)));
      goTo(0);
      canvas.dataset.ready = "1";
      return;
    }
    const m = /^#shot-(\d+)$/.exec(window.location.hash);
    const want = m ? S.data.shots.findIndex((s) => s.index === Number(m[1])) : 0;
    showShots(want);
    canvas.dataset.ready = "1";
  }
  start().catch((err) => toast(`Could not load the review: ${err.message}`));
}
