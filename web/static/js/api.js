// Small helpers shared by the pages: JSON fetches (with the optional bearer token), page data, toasts.
import { jobStatusUrl } from "./urls.js";

/** The bearer token, when the server was started with MONOSHOT_API_TOKEN (kept in localStorage). */
export function token() {
  try { return window.localStorage.getItem("monoshot-token") || ""; } catch { return ""; }
}

export function authHeaders(extra = {}) {
  const t = token();
  return t ? { ...extra, Authorization: `Bearer ${t}` } : { ...extra };
}

/** An error with the server's problem document's detail as message. */
export class ApiError extends Error {
  constructor(status, detail, body) { super(detail); this.status = status; this.body = body; }
}

async function parse(resp) {
  const type = resp.headers.get("content-type") || "";
  const body = type.includes("json") ? await resp.json() : await resp.text();
  if (!resp.ok) {
    const detail = (body && (body.detail || body.error || body.title)) || `HTTP ${resp.status}`;
    throw new ApiError(resp.status, typeof detail === "string" ? detail : JSON.stringify(detail), body);
  }
  return body;
}

export async function getJSON(url) {
  return parse(await fetch(url, { headers: authHeaders({ Accept: "application/json" }) }));
}

export async function sendJSON(method, url, data, extraHeaders = {}) {
  return parse(await fetch(url, {
    method,
    headers: authHeaders({ "Content-Type": "application/json", Accept: "application/json", ...extraHeaders }),
    body: JSON.stringify(data),
  }));
}

/** The JSON the server rendered into <script type="application/json" id="page-data">. */
export function pageData() {
  const el = document.getElementById("page-data");
  return el ? JSON.parse(el.textContent) : {};
}

let toastTimer = 0;
export function toast(message) {
  const el = document.getElementById("toast");
  if (!el) return;
  el.textContent = message;
  el.classList.add("show");
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => el.classList.remove("show"), 3500);
}

/** Create an element with text (never HTML) and attributes. */
export function el(tag, attrs = {}, text = null) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") node.className = v; else node.setAttribute(k, v === true ? "" : String(v));
  }
  if (text !== null && text !== undefined) node.textContent = String(text);
  return node;
}

export function fmt(value, digits = 2) {
  return value === null || value === undefined || Number.isNaN(value) ? "–" : Number(value).toFixed(digits);
}

export const TERMINAL = new Set(["succeeded", "failed", "dead", "cancelled"]);

/** What a succeeded job came to, in a few words: "2 shots" or "no shot found: <why>". */
export function outcomeText(job) {
  const o = job && job.outcome;
  if (!o) return "done";
  return o.n_shots ? `done: ${o.summary}` : o.summary;
}

/**
 * Poll the job until a terminal state; onUpdate(job) after each poll. By default the page view of
 * the job (GET /ui-api/jobs/{id}: the error names the clip, a finished job has its ``outcome``).
 */
export async function pollJob(jobId, onUpdate, intervalMs = 500, url = jobStatusUrl) {
  for (;;) {
    let job;
    try {
      job = await getJSON(url(jobId));
    } catch (err) {
      if (err.status === 404) throw err;
      await new Promise((r) => setTimeout(r, intervalMs * 4));
      continue;
    }
    onUpdate(job);
    if (TERMINAL.has(job.state)) return job;
    await new Promise((r) => setTimeout(r, intervalMs));
  }
}

/**
 * Load an image from the API. With a token configured, <img src> cannot send the bearer header, so
 * the bytes are fetched with it and shown through a blob: URL (revoke it with releaseImage).
 */
export function loadImage(url) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.addEventListener("load", () => resolve(img));
    img.addEventListener("error", () => reject(new Error(`could not load ${url}`)));
    if (!token()) { img.src = url; return; }
    fetch(url, { headers: authHeaders() })
      .then((r) => { if (!r.ok) throw new Error(`HTTP ${r.status}`); return r.blob(); })
      .then((b) => { img.src = URL.createObjectURL(b); })
      .catch(reject);
  });
}

export function releaseImage(img) {
  if (img && img.src.startsWith("blob:")) URL.revokeObjectURL(img.src);
}
