// Library page: multi-file upload with per-file progress (XMLHttpRequest), then analysis progress by
// polling GET /api/jobs/{id}; start analysis with a chosen calibration; tag player and session; rename a
// clip (PATCH /api/videos/{id}) or delete it after a confirmation (its queued/running jobs cancelled first).
// The page's module entry: the code is in pages/library.js.
import { init } from "./pages/library.js";

init();
