// Calibration editor: click image points on the frame, pair them with court-template world points (or
// typed ones), drag to adjust, and re-solve on the server after every change (per-point error, RMS,
// warnings, and the projected court lines / axes / rim drawn back over the frame).
// The page's module entry: the code is in pages/calibration.js.
import { init } from "./pages/calibration.js";

init();
