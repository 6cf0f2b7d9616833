// Shot review: server frames (frame-accurate), keyboard stepping, play at real speed or 1/4, the
// tracked observations and the fitted trajectory drawn over the frame, the shot's numbers with
// uncertainties, side and top views, and the coach's corrections (release frame, excluded detections)
// that re-fit the shot into a new version.
// The page's module entry: the code is in pages/review.js.
import { init } from "./pages/review.js";

init();
