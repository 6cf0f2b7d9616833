// Library page: multi-file upload with per-file progress (XMLHttpRequest), then analysis progress by
// polling GET /ui-api/jobs/{id} (a finished analysis says how many shots, or why none; an error names the
// clip); start analysis with a chosen calibration; tag player and session; rename a clip (PATCH
// /api/videos/{id}) or delete it after a confirmation (its queued/running jobs cancelled first). A clip
// uploaded here, in another tab or through the API joins the table without a reload (GET /api/videos,
// polled while the page is visible).
import { authHeaders, el, getJSON, loadImage, outcomeText, pageData, pollJob, sendJSON, toast, TERMINAL } from "../api.js";
import {
  cancelJobUrl, frameUrl, jobPage, jobUrl, jobsUrl, newCalibrationPage, newestVideosUrl, tagsUrl, videoJobsUrl,
  videoUrl, videosUrl,
} from "../urls.js";

/** How often the library looks for clips added elsewhere (ms), and how many of the newest it reads. */
const NEW_CLIPS_POLL_MS = 3000;
const NEW_CLIPS_PAGE = 50;

function newId() {
  return (crypto.randomUUID ? crypto.randomUUID() : String(Date.now()) + Math.random()).replace(/-/g, "");
}

/** Render a job's state into a status container (progress bar, state + stage or outcome, review link, error). */
export function renderJob(container, job) {
  container.replaceChildren();
  container.dataset.jobId = job.id;
  container.dataset.state = job.state;
  const bar = el("progress", { max: 1, value: job.state === "succeeded" ? 1 : job.progress || 0 });
  const stage = job.state === "running" && job.stage ? `: ${job.stage}` : "";
  const pct = job.state === "running" ? ` ${Math.round((job.progress || 0) * 100)}%` : "";
  const noShot = job.state === "succeeded" && job.outcome && !job.outcome.n_shots;
  const text = job.state === "succeeded" ? outcomeText(job) : `${job.state}${stage}${pct}`;
  const state = el("span", { class: `state ${job.state}${noShot ? " no-shot" : ""}` }, text);
  container.append(bar, " ", state);
  if (job.state === "succeeded") {
    container.append(" ", el("a", { href: jobPage(job.id), class: "review-link" }, noShot ? "review: why, and fit by hand" : "review"));
  }
  if (job.error) container.append(el("div", { class: "error small" }, job.error));
}

/** Wire up the page (called once by the page's module entry). */
export function init() {
  const data = pageData();
  const list = document.getElementById("upload-list");
  const drop = document.getElementById("dropzone");
  const input = document.getElementById("file-input");
  const autoCal = document.getElementById("auto-calibration");
  const autoStart = document.getElementById("auto-start");
  const itemTemplate = document.getElementById("upload-item");

  const queue = [];
  let uploading = false;

  /** The clip's name as the library shows it (its row, else the upload's file name). */
  function clipName(videoId) {
    const row = rowOf(videoId);
    return row ? row.querySelector(".clip-name").textContent : "";
  }

  /** Start an analysis and follow it in every status container given (the clip's row and its upload). */
  async function startJob(videoId, calibrationId, ...containers) {
    if (!calibrationId) { toast("Choose a calibration first (or create one on this clip)."); return null; }
    const boxes = containers.filter(Boolean);
    const show = (j) => boxes.forEach((c) => renderJob(c, j));
    boxes.forEach((c) => c.replaceChildren(el("span", { class: "state" }, "submitting…")));
    try {
      const job = await sendJSON("POST", jobsUrl(), { video_id: videoId, calibration_id: calibrationId, options: {} },
        { "Idempotency-Key": newId() });
      show({ progress: 0, ...job });
      const final = await pollJob(job.id, show);
      const name = clipName(videoId);
      if (final.state === "succeeded") toast(`Analysis of “${name}” ${outcomeText(final)}.`);
      else toast(`Analysis of “${name}” ${final.state}${final.error ? `: ${final.error}` : ""}`);
      return final;
    } catch (err) {
      boxes.forEach((c) => c.replaceChildren(el("span", { class: "state error" }, `could not start: ${err.message}`)));
      return null;
    }
  }

  function calSelect(id) {
    const sel = autoCal.cloneNode(true);
    sel.id = id;
    sel.options[0].textContent = "choose…";
    return sel;
  }

  function uploadOne(file, item) {
    return new Promise((resolve) => {
      const bar = item.querySelector("progress");
      const state = item.querySelector(".ustate");
      const xhr = new XMLHttpRequest();
      xhr.open("POST", videosUrl());
      for (const [k, v] of Object.entries(authHeaders({ Accept: "application/json" }))) xhr.setRequestHeader(k, v);
      xhr.upload.addEventListener("progress", (ev) => {
        if (ev.lengthComputable) {
          bar.value = ev.loaded / ev.total;
          state.textContent = `uploading ${Math.round((100 * ev.loaded) / ev.total)}%`;
        }
      });
      xhr.upload.addEventListener("load", () => { state.textContent = "checking the video…"; });
      xhr.addEventListener("load", () => {
        let body = null;
        try { body = JSON.parse(xhr.responseText); } catch { body = null; }
        if (xhr.status === 200 || xhr.status === 201) {
          bar.value = 1;
          state.textContent = xhr.status === 200 ? "already in the library" : "uploaded";
          state.className = "ustate done";
          resolve(body);
        } else {
          state.textContent = `failed: ${(body && (body.detail || body.title)) || `HTTP ${xhr.status}`}`;
          state.className = "ustate failed";
          resolve(null);
        }
      });
      xhr.addEventListener("error", () => { state.textContent = "failed: network error"; state.className = "ustate failed"; resolve(null); });
      const form = new FormData();
      form.append("file", file, file.name);
      xhr.send(form);
    });
  }

  async function afterUpload(video, item) {
    const status = el("div", { class: "job-status" });
    const controls = el("div", { class: "row gap" });
    const sel = calSelect(`ucal-${video.id}`);
    sel.value = autoCal.value;
    const label = el("label", { for: sel.id, class: "visually-hidden" }, `Calibration for ${video.original_name}`);
    const go = el("button", { type: "button" }, "Analyse");
    const calLink = el("a", { href: newCalibrationPage(video.id), class: "small" }, "new calibration on this clip");
    controls.append(label, sel, go, calLink);
    item.append(controls, status);
    const row = addClipRow(video);
    const rowStatus = () => rowOf(video.id)?.querySelector(".job-status");
    go.addEventListener("click", () => startJob(video.id, sel.value, status, rowStatus()));
    item.dataset.videoId = video.id;
    if (row && autoCal.value) row.querySelector(".cal-select").value = autoCal.value;
    if (autoStart.checked && autoCal.value) await startJob(video.id, autoCal.value, status, rowStatus());
  }

  async function pump() {
    if (uploading) return;
    uploading = true;
    while (queue.length) {
      const { file, item } = queue.shift();
      const video = await uploadOne(file, item);
      if (video) afterUpload(video, item); // analysis progress runs while the next file uploads
    }
    uploading = false;
  }

  function addFiles(files) {
    for (const file of files) {
      const item = itemTemplate.content.firstElementChild.cloneNode(true);
      item.querySelector(".fname").textContent = `${file.name} (${(file.size / 1e6).toFixed(1)} MB)`;
      list.append(item);
      queue.push({ file, item });
    }
    pump();
  }

  input.addEventListener("change", () => { addFiles([...input.files]); input.value = ""; });
  drop.addEventListener("click", (ev) => { if (ev.target.tagName !== "LABEL" && ev.target !== input) input.click(); });
  drop.addEventListener("keydown", (ev) => { if (ev.key === "Enter" || ev.key === " ") { ev.preventDefault(); input.click(); } });
  for (const type of ["dragenter", "dragover"]) {
    drop.addEventListener(type, (ev) => { ev.preventDefault(); drop.classList.add("over"); });
  }
  for (const type of ["dragleave", "drop"]) drop.addEventListener(type, () => drop.classList.remove("over"));
  drop.addEventListener("drop", (ev) => {
    ev.preventDefault();
    const files = [...(ev.dataTransfer?.files || [])];
    if (files.length) addFiles(files);
  });

  const rowsBody = document.getElementById("clip-rows");
  const rowTemplate = document.getElementById("clip-row");
  const rowOf = (videoId) => [...rowsBody.querySelectorAll("tr[data-video-id]")].find((r) => r.dataset.videoId === videoId) || null;
  /** Clips deleted on this page: a listing read before the delete finished must not bring them back. */
  const gone = new Set();

  // Each clip's row: start analysis, follow a running job, save tags, rename, delete, its thumbnail.
  function wireRow(row) {
    const videoId = row.dataset.videoId;
    const status = row.querySelector(".job-status");
    row.querySelector("button.start").addEventListener("click", () => startJob(videoId, row.querySelector(".cal-select").value, status));
    if (status.dataset.jobId && !TERMINAL.has(status.dataset.state)) {
      pollJob(status.dataset.jobId, (j) => renderJob(status, j)).catch(() => {});
    }
    wireTags(row.querySelector("form.tags"));
    setupRename(row);
    row.querySelector("button.delete-clip").addEventListener("click", () => {
      deleteClip(row).catch((err) => toast(`Not deleted: ${err.message}`));
    });
    const img = row.querySelector("img.thumb[data-src]");
    if (img) loadImage(img.dataset.src).then((loaded) => { img.src = loaded.src; }).catch(() => img.classList.add("missing"));
  }

  /** A row for a clip that is not in the table yet (uploaded here or elsewhere), at the top; null if present. */
  function addClipRow(video) {
    if (rowOf(video.id) || gone.has(video.id)) return null;
    const row = rowTemplate.content.querySelector("tr").cloneNode(true);
    const id = video.id;
    row.dataset.videoId = id;
    row.querySelector(".clip-name").textContent = video.original_name;
    const nameInput = row.querySelector("form.rename-form input[name=name]");
    nameInput.id = `name-${id}`;
    nameInput.value = video.original_name;
    row.querySelector("form.rename-form label").htmlFor = nameInput.id;
    const created = (video.created_at || "").slice(0, 16).replace("T", " ");
    row.querySelector(".clip-meta").textContent =
      `${video.width}x${video.height}, ${Number(video.fps).toFixed(2)} fps, ${Number(video.duration_s).toFixed(1)} s · ${created} UTC`;
    const tags = row.querySelector("form.tags");
    tags.dataset.videoId = id;
    tags.querySelector("input[name=player]").value = video.player || "";
    tags.querySelector("input[name=session_date]").value = video.session_date || "";
    const sel = row.querySelector("select.cal-select");
    sel.id = `cal-${id}`;
    const calLabel = row.querySelector("label.cal-label");
    calLabel.htmlFor = sel.id;
    calLabel.textContent = `Calibration for ${video.original_name}`;
    const made = (data.calibrations || []).find((c) => c.video_id === id);
    if (made) sel.value = made.id;
    row.querySelector("a.new-cal").href = newCalibrationPage(id);
    row.querySelector("img.thumb").dataset.src = frameUrl(id, 0);
    row.classList.add("new-clip");
    rowsBody.prepend(row);
    document.getElementById("no-clips")?.remove();
    wireRow(row);
    return row;
  }

  /** Clips added since the page was rendered (another tab, another coach, the API) join the table. */
  async function watchNewClips() {
    for (;;) {
      await new Promise((r) => setTimeout(r, NEW_CLIPS_POLL_MS));
      if (document.visibilityState !== "visible") continue;
      try {
        const page = await getJSON(newestVideosUrl(NEW_CLIPS_PAGE));
        for (const video of [...page].reverse()) addClipRow(video); // newest ends on top
      } catch { /* offline for a moment: try again at the next tick */ }
    }
  }

  function wireTags(form) {
    form.addEventListener("submit", async (ev) => {
      ev.preventDefault();
      const fd = new FormData(form);
      try {
        await sendJSON("POST", tagsUrl(form.dataset.videoId),
          { player: fd.get("player") || "", session_date: fd.get("session_date") || "" });
        toast("Tags saved.");
      } catch (err) { toast(`Tags not saved: ${err.message}`); }
    });
  }

  /** One operation (rename or delete) per clip at a time: its buttons are disabled while one runs, so a
   *  double click neither sends a request twice nor opens the delete dialog over itself. */
  function setBusy(row, busy) {
    if (busy) row.dataset.busy = "1"; else delete row.dataset.busy;
    for (const b of row.querySelectorAll("button.rename, button.delete-clip, form.rename-form button")) b.disabled = busy;
  }
  const isBusy = (row) => row.dataset.busy === "1";

  // Rename: the name turns into a field; Enter or "Save name" saves, Escape or "Cancel" leaves it.
  function setupRename(row) {
    const videoId = row.dataset.videoId;
    const nameEl = row.querySelector(".clip-name");
    const form = row.querySelector("form.rename-form");
    const input = form.querySelector("input[name=name]");
    const button = row.querySelector("button.rename");
    const open = () => {
      input.value = nameEl.textContent;
      nameEl.hidden = true; button.hidden = true; form.hidden = false;
      input.focus(); input.select();
    };
    const close = () => { form.hidden = true; nameEl.hidden = false; button.hidden = false; button.focus(); };
    button.addEventListener("click", () => { if (!isBusy(row)) open(); });
    form.querySelector("button.cancel-rename").addEventListener("click", close);
    input.addEventListener("keydown", (ev) => { if (ev.key === "Escape") { ev.preventDefault(); close(); } });
    form.addEventListener("submit", async (ev) => {
      ev.preventDefault();
      if (isBusy(row)) return; // Enter pressed again while the name is being saved
      const name = input.value.trim();
      if (!name) { toast("A clip needs a name."); input.focus(); return; }
      setBusy(row, true);
      let saved = false;
      try {
        const video = await sendJSON("PATCH", videoUrl(videoId), { original_name: name });
        nameEl.textContent = video.original_name;
        saved = true;
        toast("Clip renamed.");
      } catch (err) {
        toast(`Not renamed: ${err.message}`);
      } finally {
        setBusy(row, false);
      }
      if (saved) close(); else input.focus();
    });
  }

  const deleteDialog = document.getElementById("delete-dialog");

  /** Ask in the page's own dialog; resolves true only for the "Delete" button (Escape keeps the clip). */
  function confirmDelete(name, active) {
    if (deleteDialog.open) return Promise.resolve(false); // showModal on an open dialog throws
    document.getElementById("delete-name").textContent = name;
    document.getElementById("delete-active").hidden = !active;
    deleteDialog.returnValue = "";
    deleteDialog.showModal();
    document.getElementById("delete-keep").focus(); // the safe answer is the default
    return new Promise((resolve) => {
      deleteDialog.addEventListener("close", () => resolve(deleteDialog.returnValue === "delete"), { once: true });
    });
  }

  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

  /** Cancel the clip's unfinished jobs and wait (bounded) until they stopped: a running job stops at its
   *  worker's next heartbeat, and the API refuses to delete a clip while a job on it is active (409). */
  async function stopJobs(jobs) {
    for (const job of jobs) {
      try { await sendJSON("POST", cancelJobUrl(job.id), {}); } catch (err) {
        if (err.status !== 409) throw err; // 409: it finished meanwhile, nothing to cancel
      }
    }
    const deadline = Date.now() + 60_000;
    for (const job of jobs) {
      for (;;) {
        const now = await getJSON(jobUrl(job.id));
        if (TERMINAL.has(now.state)) break;
        if (Date.now() > deadline) throw new Error("its analysis did not stop within a minute; try again shortly");
        await sleep(500);
      }
    }
  }

  /** Every queued or running job of a clip: filtered by state on the server and paged (a clip with
   *  thousands of finished analyses still has its one queued job found). */
  async function activeJobs(videoId) {
    const PAGE = 1000; // the API's largest page
    const found = [];
    for (const state of ["queued", "running"]) {
      for (let offset = 0; ; offset += PAGE) {
        const page = await getJSON(videoJobsUrl(videoId, state, PAGE, offset));
        found.push(...page);
        if (page.length < PAGE) break;
      }
    }
    return [...new Map(found.map((j) => [j.id, j])).values()]; // a job that moved on between pages counts once
  }

  async function deleteClip(row) {
    if (isBusy(row)) return;
    setBusy(row, true);
    try {
      await deleteClipSteps(row);
    } finally {
      if (row.isConnected) setBusy(row, false);
    }
  }

  async function deleteClipSteps(row) {
    const videoId = row.dataset.videoId;
    const name = row.querySelector(".clip-name").textContent;
    let active = [];
    try {
      active = await activeJobs(videoId);
    } catch (err) { toast(`Cannot delete: ${err.message}`); return; }
    if (!(await confirmDelete(name, active.length > 0))) return;
    row.classList.add("deleting");
    try {
      if (active.length) {
        row.querySelector(".job-status").replaceChildren(el("span", { class: "state" }, "cancelling…"));
        await stopJobs(active);
      }
      await sendJSON("DELETE", videoUrl(videoId));
      gone.add(videoId);
      row.remove();
      if (!document.querySelector("#clip-rows tr[data-video-id]")) {
        document.getElementById("clips").before(el("p", { id: "no-clips", class: "muted" }, "No clips yet. Add one above."));
      }
      toast(`Deleted “${name}”.`);
    } catch (err) {
      row.classList.remove("deleting");
      toast(`Not deleted: ${err.message}`);
    }
  }

  for (const row of rowsBody.querySelectorAll("tr[data-video-id]")) wireRow(row);
  watchNewClips();
}
