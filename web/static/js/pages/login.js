// Sign-in for a server started with MONOSHOT_API_TOKEN: keep the token in localStorage (sent as a
// bearer header by the pages' API calls) and in a SameSite=Strict cookie (for page loads and the CSV
// download), check it against the API, then reload the page that asked for it.
import { videosUrl } from "../urls.js";

/** Wire up the page (called once by the page's module entry). */
export function init() {
  const form = document.getElementById("login-form");
  const status = document.getElementById("login-status");

  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const token = document.getElementById("token-input").value.trim();
    if (!token) return;
    const resp = await fetch(videosUrl(), { headers: { Authorization: `Bearer ${token}` } });
    if (resp.status === 401) { status.textContent = "That token is not accepted."; return; }
    window.localStorage.setItem("monoshot-token", token);
    document.cookie = `monoshot_token=${encodeURIComponent(token)}; Path=/; SameSite=Strict`;
    window.location.reload();
  });
}
