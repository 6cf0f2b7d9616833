// Every path the pages fetch or link to, built in one place (the server's routes: docs/ui.md, docs/api.md).
const enc = encodeURIComponent;

// ------------------------------------------------------------------ REST API (/api)
export const videosUrl = () => "/api/videos";
/** The newest ``limit`` videos (the library looks for clips added meanwhile). */
export const newestVideosUrl = (limit) => `/api/videos?limit=${limit}`;
export const videoUrl = (videoId) => `/api/videos/${enc(videoId)}`;
export const frameUrl = (videoId, n) => `/api/videos/${enc(videoId)}/frames/${n}.jpg`;
export const calibrationsUrl = () => "/api/calibrations";
export const calibrationUrl = (calibrationId) => `/api/calibrations/${enc(calibrationId)}`;
export const jobsUrl = () => "/api/jobs";
export const jobUrl = (jobId) => `/api/jobs/${enc(jobId)}`;
export const cancelJobUrl = (jobId) => `/api/jobs/${enc(jobId)}/cancel`;
/** One page of a video's jobs in one state, newest first. */
export const videoJobsUrl = (videoId, state, limit, offset) =>
  `/api/jobs?video_id=${enc(videoId)}&state=${state}&limit=${limit}&offset=${offset}`;

// ------------------------------------------------------------------ page-only endpoints (/ui-api)
export const solveUrl = () => "/ui-api/calibrations/solve";
export const gyroflowUrl = () => "/ui-api/lens/gyroflow";
export const reviewDataUrl = (jobId) => `/ui-api/jobs/${enc(jobId)}/review`;
/** The job in the coach's words: the clip's name in its error, its outcome (shots, or why none). */
export const jobStatusUrl = (jobId) => `/ui-api/jobs/${enc(jobId)}`;
export const manualShotUrl = (jobId) => `/ui-api/jobs/${enc(jobId)}/shots/manual`;
export const refitUrl = (jobId, index) => `/ui-api/jobs/${enc(jobId)}/shots/${index}/refit`;
export const tagsUrl = (videoId) => `/ui-api/videos/${enc(videoId)}/tags`;
export const shotExcludedUrl = (shotId, excluded) => `/ui-api/shots/${enc(shotId)}/excluded?excluded=${excluded}`;

// ------------------------------------------------------------------ pages
export const jobPage = (jobId) => `/jobs/${enc(jobId)}`;
export const newCalibrationPage = (videoId) => `/calibrations/new?video_id=${enc(videoId)}`;
/** The editor on a saved calibration, on a frame of ``videoId`` when given. */
export const calibrationPage = (calibrationId, videoId = null) =>
  `/calibrations/${enc(calibrationId)}${videoId ? `?video_id=${enc(videoId)}` : ""}`;
