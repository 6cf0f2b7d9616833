// Canvas helpers shared by the calibration editor and the shot review: the frame, polylines (the
// court overlay, the fitted trajectory), markers at pixel centres, the zoom loupe, pointer positions.
// Image coordinates follow OpenCV: integer coordinates at pixel centres, so drawing adds 0.5.

/** A function turning CSS pixels into canvas pixels for a canvas ``width`` image pixels wide. */
export function cssScale(canvas, width) {
  return (px) => { const r = canvas.getBoundingClientRect(); return px * (width / Math.max(1, r.width)); };
}

/** The frame image scaled to the canvas, or a dark grey placeholder while there is none. */
export function drawFrame(ctx, image, width, height) {
  if (image) ctx.drawImage(image, 0, 0, width, height);
  else { ctx.fillStyle = "#222"; ctx.fillRect(0, 0, width, height); }
}

/** Stroke a polyline of [u, v] image points with the current style. */
export function drawPolyline(ctx, pts) {
  ctx.beginPath();
  pts.forEach((q, i) => (i ? ctx.lineTo(q[0] + 0.5, q[1] + 0.5) : ctx.moveTo(q[0] + 0.5, q[1] + 0.5)));
  ctx.stroke();
}

/** Add a circle around image point (u, v) to the current path. */
export function circlePath(ctx, u, v, radius) {
  ctx.arc(u + 0.5, v + 0.5, radius, 0, 2 * Math.PI);
}

/** Add a cross hair (half-length ``half`` canvas pixels) at image point (u, v) to the current path. */
export function crosshairPath(ctx, u, v, half) {
  ctx.moveTo(u + 0.5 - half, v + 0.5); ctx.lineTo(u + 0.5 + half, v + 0.5);
  ctx.moveTo(u + 0.5, v + 0.5 - half); ctx.lineTo(u + 0.5, v + 0.5 + half);
}

/** Stroke a diagonal cross (half-size ``half``) centred on image point (u, v). */
export function drawX(ctx, u, v, half) {
  const x = u + 0.5, y = v + 0.5;
  ctx.beginPath(); ctx.moveTo(x - half, y - half); ctx.lineTo(x + half, y + half);
  ctx.moveTo(x + half, y - half); ctx.lineTo(x - half, y + half); ctx.stroke();
}

/**
 * The loupe: ``zoom`` times the bare frame around image point (u, v) on a square canvas context, with
 * small rings on the ``marks`` ([u, v] image points) and a cross hair at the centre.
 */
export function drawZoom(lctx, image, u, v, zoom, marks = []) {
  const size = lctx.canvas.width;
  const span = size / zoom;
  lctx.imageSmoothingEnabled = false;
  lctx.fillStyle = "#000";
  lctx.fillRect(0, 0, size, size);
  // Continuous image coordinate of the pointer is (u + 0.5, v + 0.5) (pixel centres at integers).
  const x0 = u + 0.5 - span / 2, y0 = v + 0.5 - span / 2;
  lctx.drawImage(image, x0, y0, span, span, 0, 0, size, size);
  lctx.strokeStyle = "#00e5ff";
  lctx.lineWidth = 1.5;
  for (const m of marks) {
    const lx = (m[0] + 0.5 - x0) * zoom, ly = (m[1] + 0.5 - y0) * zoom;
    if (lx < -10 || ly < -10 || lx > size + 10 || ly > size + 10) continue;
    lctx.beginPath(); lctx.arc(lx, ly, 4, 0, 2 * Math.PI); lctx.stroke();
  }
  lctx.strokeStyle = "#ffd600";
  lctx.lineWidth = 1;
  lctx.beginPath();
  lctx.moveTo(size / 2, 0); lctx.lineTo(size / 2, size);
  lctx.moveTo(0, size / 2); lctx.lineTo(size, size / 2);
  lctx.stroke();
}

/** Pointer position in image pixels of a canvas showing a ``width`` x ``height`` image. */
export function imagePoint(canvas, width, height, ev) {
  const r = canvas.getBoundingClientRect();
  return [((ev.clientX - r.left) * width) / r.width - 0.5, ((ev.clientY - r.top) * height) / r.height - 0.5];
}
