// Session summary plots: speed vs elevation scatter, trend over the session, release height.
// The page's module entry: the code is in pages/session.js.
import { init } from "./pages/session.js";

init();
