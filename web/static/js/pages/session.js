// Session summary plots: speed vs elevation scatter, trend over the session, release height.
import { pageData } from "../api.js";
import { dots, extent, frame, polyline, svgEl } from "../plot.js";

/** Wire up the page (called once by the page's module entry). */
export function init() {
  const data = pageData();
  const shots = data.shots || [];
  const ok = (v) => v !== null && v !== undefined && Number.isFinite(v);

  function scatter() {
    const svg = document.getElementById("scatter");
    const pts = shots.filter((s) => ok(s.elevation_deg) && ok(s.speed_mps)).map((s) => [s.elevation_deg, s.speed_mps]);
    if (!pts.length) return;
    const p = frame(svg, { xDomain: extent(pts.map((q) => q[0]), 0.15), yDomain: extent(pts.map((q) => q[1]), 0.15),
      xLabel: "elevation angle (deg)", yLabel: "release speed (m/s)" });
    dots(p, pts, "series-a", 5, shots.map((s) => `shot ${s.n}: ${s.speed_mps?.toFixed(2)} m/s, ${s.elevation_deg?.toFixed(1)} deg`));
  }

  /** One quantity over the session: a line through the shots, dots, and +/- 1 sigma bars. */
  function trend(svgId, key, uncKey, label) {
    const svg = document.getElementById(svgId);
    const pts = shots.filter((s) => ok(s[key])).map((s) => [s.n, s[key], ok(s[uncKey]) ? s[uncKey] : 0]);
    if (!pts.length) return;
    const lo = pts.map((q) => q[1] - q[2]), hi = pts.map((q) => q[1] + q[2]);
    const p = frame(svg, { xDomain: [0.5, shots.length + 0.5], yDomain: extent([...lo, ...hi], 0.2),
      xLabel: "shot number", yLabel: label, integerX: true });
    for (const [n, v, u] of pts) {
      if (u > 0) p.g.append(svgEl("line", { x1: p.x(n), x2: p.x(n), y1: p.y(v - u), y2: p.y(v + u), class: "errbar" }));
    }
    const line = polyline(p, pts.map((q) => [q[0], q[1]]), "series-a");
    line.setAttribute("fill", "none");
    dots(p, pts.map((q) => [q[0], q[1]]), "series-a", 4, shots.map((s) => `shot ${s.n}: ${ok(s[key]) ? s[key].toFixed(2) : "–"}`));
  }

  function height() {
    const svg = document.getElementById("height");
    const pts = shots.filter((s) => ok(s.release_height_m)).map((s) => [s.n, s.release_height_m]);
    if (!pts.length) return;
    const p = frame(svg, { xDomain: [0.5, shots.length + 0.5], yDomain: extent(pts.map((q) => q[1]), 0.3),
      xLabel: "shot number", yLabel: "release height (m)", integerX: true });
    dots(p, pts, "series-a", 5);
  }

  scatter();
  trend("trend-speed", "speed_mps", "speed_unc_mps", "release speed (m/s)");
  trend("trend-elevation", "elevation_deg", "elevation_unc_deg", "elevation angle (deg)");
  height();
}
