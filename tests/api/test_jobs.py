"""Jobs, batches, results, shots.csv and /api/shots through the API, with the real queue functions
playing the worker's part (claim, complete) on a real SQLite file."""

from __future__ import annotations

import csv
import io
import shutil
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests import factories


@pytest.fixture
def refs(session_factory: Any) -> dict[str, str]:
    vid = factories.insert_video_row(session_factory, player="Ann")
    cid = factories.insert_calibration_row(session_factory, video_id=vid)
    return {"video_id": vid, "calibration_id": cid}


def result_doc(n_shots: int) -> dict[str, Any]:
    shots = []
    for i in range(n_shots):
        shots.append({
            "release": {"frame": 10 + i, "time_s": 0.1 * (10 + i), "position_m": [0.2, 1.9 + 0.01 * i, -1.0]},
            "speed_mps": 7.0 + i, "elevation_deg": 50.0, "azimuth_deg": 1.0 * i,
            "uncertainty": {"speed_mps": 0.05, "elevation_deg": 0.4, "azimuth_deg": 0.5},
            "trajectory": [], "observations": [],
            "fit": {"method": "reprojection", "rmse_px": 0.7, "n_points": 40},
        })
    if shots:
        shots[0]["outcome"] = {"result": "make", "kind": "swish", "confidence": 0.9, "frames": [40, 41],
                               "method": "flight+image", "reason": "through the ring"}
        shots[0]["rim"] = {"entry_angle_deg": 44.0, "depth_m": 0.05, "left_right_m": -0.02, "time_s": 1.3,
                           "position_m": [4.2, 3.05, 0.0], "rim_centre_m": [4.2, 3.05, 0.0]}
    return {"schema": "monoshot.result/1", "video": {"fps": 30.0, "frame_count": 30, "width": 64, "height": 64},
            "calibration": {"reprojection_error_px": 0.1, "camera_position_m": [1, 2.5, 8]},
            "shots": shots, "warnings": []}


def run_one_job(app: Any, n_shots: int) -> str:
    """Claim the next job and complete it with a result, as the worker does."""
    from app import queue
    from worker.results import shot_rows

    claimed = queue.claim(app.state.engine, worker_id="test-worker", lease_seconds=30)
    assert claimed is not None
    doc = result_doc(n_shots)
    rows = shot_rows(doc, job_id=claimed.id, video_id=claimed.video_id, calibration_id=claimed.calibration_id)
    assert queue.complete(app.state.engine, claimed.id, claimed.token, doc, rows)
    return claimed.id


def test_submit_get_and_list(client: TestClient, refs: dict[str, str]) -> None:
    r = client.post("/api/jobs", json={**refs, "options": {"method": "reprojection"}})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["state"] == "queued" and r.headers["location"] == f"/api/jobs/{job['id']}"
    one = client.get(r.headers["location"]).json()
    for key in ("id", "state", "progress", "stage", "attempts", "error", "created_at", "started_at", "finished_at"):
        assert key in one
    assert one["options"] == {"method": "reprojection"} and one["progress"] == 0.0 and one["attempts"] == 0
    assert one["created_at"].endswith(("+00:00", "Z"))
    assert [j["id"] for j in client.get("/api/jobs", params={"state": "queued"}).json()] == [job["id"]]
    assert client.get("/api/jobs", params={"state": "running"}).json() == []
    assert len(client.get("/api/jobs", params={"video_id": refs["video_id"]}).json()) == 1
    assert client.get("/api/jobs", params={"video_id": "0" * 32}).json() == []
    assert client.get("/api/jobs", params={"state": "bogus"}).status_code == 422


def test_unknown_refs_422(client: TestClient, refs: dict[str, str]) -> None:
    r = client.post("/api/jobs", json={**refs, "video_id": "0" * 32})
    assert r.status_code == 422 and "video" in r.json()["detail"]
    r = client.post("/api/jobs", json={**refs, "calibration_id": "../x"})
    assert r.status_code == 422 and "calibration" in r.json()["detail"]
    assert client.get("/api/jobs").json() == []


def test_fault_option_refused_unless_enabled(client: TestClient, refs: dict[str, str]) -> None:
    r = client.post("/api/jobs", json={**refs, "options": {"_fault": "segfault"}})
    assert r.status_code == 422 and "_fault" in r.json()["detail"]


@pytest.mark.parametrize("options, option, needle", [
    ({"methd": "fixed-depth"}, "methd", "unknown option 'methd'; known: "),
    ({"method": "x"}, "method", "option 'method' must be 'reprojection' or 'fixed-depth'"),
    ({"physics": {"cd": "abc"}}, "physics.cd", "option 'physics.cd' must be a number, not 'abc'"),
    ({"max_bridge_frames": "5"}, "max_bridge_frames", "must be an integer"),
    ({"physics": "heavy"}, "physics", "option 'physics' must be an object"),
    ({"physics": {"radius_m": 0}}, "physics.radius_m", "option 'physics.radius_m' must be greater than 0 and at "
                                                       "most 0.5 (metres), not 0"),
    ({"conf_threshold": 7}, "conf_threshold", "must be greater than 0 and at most 1 (a detector score), not 7"),
    ({"max_bridge_frames": -3}, "max_bridge_frames", "must be at least 0 and at most 1000 (frames), not -3"),
], ids=["typo", "bad-method", "physics-type", "int-type", "physics-not-object", "radius-0", "conf-7", "bridge-neg"])
def test_bad_options_refused_at_submit(client: TestClient, refs: dict[str, str], options: dict, option: str,
                                       needle: str) -> None:
    r = client.post("/api/jobs", json={**refs, "options": options}, headers={"Idempotency-Key": "k-" + option})
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert needle in body["detail"] and "\n" not in body["detail"]
    assert body["status"] == 422 and body["code"] == "bad_option" and body["option"] == option
    assert "method" in body["known"] or "cd" in body["known"]
    assert client.get("/api/jobs").json() == []  # nothing stored
    # The same key with good options is a fresh job (the rejected request left no trace).
    ok = client.post("/api/jobs", json={**refs, "options": {"method": "fixed-depth", "physics": {"cd": 0.5}}},
                     headers={"Idempotency-Key": "k-" + option})
    assert ok.status_code == 202, ok.text
    assert client.get(f"/api/jobs/{ok.json()['id']}").json()["options"] == {"method": "fixed-depth",
                                                                             "physics": {"cd": 0.5}}


def _model_refused(client: TestClient, refs: dict[str, str], option: str, value: str) -> str:
    r = client.post("/api/jobs", json={**refs, "options": {option: value}})
    assert r.status_code == 422, (value, r.text)
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert body["code"] == "bad_option" and body["option"] == option and "\n" not in body["detail"]
    return body["detail"]


def test_model_options_from_clients_stay_inside_the_models_folders(client: TestClient, refs: dict[str, str],
                                                                   settings: Any, tmp_path: Path) -> None:
    """A REST client names 'blazepose' or a file of the models folder (MONOSHOT_MODELS_DIR, default
    <data_dir>/models, plus the shipped worker/models); any other server path is one and the same 422,
    whether or not the file exists, so the API tells nothing about the server's files."""
    assert settings.models_dir == settings.data_dir / "models"
    models = settings.models_dir
    models.mkdir(parents=True)
    shipped = Path(__file__).resolve().parents[2] / "worker" / "models" / "release_net.onnx"
    shutil.copyfile(shipped, models / "ball.onnx")
    outside = tmp_path / "outside.onnx"
    shutil.copyfile(shipped, outside)
    (models / "escape.onnx").symlink_to(outside)

    def stored(options: dict[str, Any]) -> dict[str, Any]:
        r = client.post("/api/jobs", json={**refs, "options": options})
        assert r.status_code == 202, r.text
        return client.get(f"/api/jobs/{r.json()['id']}").json()["options"]

    # Accepted: a bare name (resolved to the file the worker opens), a path inside, the shipped folder, a name.
    assert stored({"ball_model": "ball.onnx"})["ball_model"] == str((models / "ball.onnx").resolve())
    assert stored({"ball_model": str(models / "ball.onnx")})["ball_model"] == str((models / "ball.onnx").resolve())
    assert stored({"release_model": "release_net.onnx"})["release_model"] == str(shipped)
    assert stored({"pose_model": "blazepose"})["pose_model"] == "blazepose"
    n_jobs = len(client.get("/api/jobs").json())

    # Refused, with the same words for a file that exists and one that does not.
    details = {}
    for value in ("/etc/passwd", "/etc/no-such-file-here", str(outside), str(tmp_path / "missing.onnx"),
                  "../outside.onnx", "../../../../etc/passwd", f"{models}/../../outside.onnx", "escape.onnx",
                  "missing.onnx", "", "blazepose2"):
        details[value] = _model_refused(client, refs, "pose_model", value)
    for value, detail in details.items():
        assert detail.replace(repr(value[:37] + "..." if len(value) > 40 else value), "X") == \
            "option 'pose_model' must be 'blazepose' or the name of a model file in the service's models folder " \
            "(MONOSHOT_MODELS_DIR), not X", detail
    assert "blazepose" not in _model_refused(client, refs, "ball_model", "/etc/passwd")
    assert "release_model" in _model_refused(client, refs, "release_model", str(outside))
    assert len(client.get("/api/jobs").json()) == n_jobs  # nothing stored

    # Batches: the same rule, and the stored options carry the resolved path.
    items = [{**refs, "options": {"ball_model": "ball.onnx"}}] * 3
    r = client.post("/api/batches", json={"items": items})
    assert r.status_code == 202, r.text
    job = client.get(f"/api/jobs/{r.json()['job_ids'][2]}").json()
    assert job["options"]["ball_model"] == str((models / "ball.onnx").resolve())
    r = client.post("/api/batches", json={"items": items + [{**refs, "options": {"ball_model": "/etc/passwd"}}]})
    assert r.status_code == 422 and r.json()["item"] == 3 and r.json()["option"] == "ball_model"


def test_models_dir_from_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from app.config import SHIPPED_MODELS_DIR, Settings

    monkeypatch.setenv("MONOSHOT_MODELS_DIR", str(tmp_path / "m"))
    s = Settings(data_dir=tmp_path / "d")
    assert s.models_dir == tmp_path / "m" and s.model_dirs == (tmp_path / "m", SHIPPED_MODELS_DIR)
    assert (SHIPPED_MODELS_DIR / "release_net.onnx").is_file()


def test_options_must_be_an_object(client: TestClient, refs: dict[str, str]) -> None:
    r = client.post("/api/jobs", json={**refs, "options": ["method", "x"]})
    assert r.status_code == 422 and "options" in r.json()["detail"]
    assert client.get("/api/jobs").json() == []


def test_idempotency_key_q9(client: TestClient, refs: dict[str, str]) -> None:
    h = {"Idempotency-Key": "req-42"}
    a = client.post("/api/jobs", json=refs, headers=h)
    b = client.post("/api/jobs", json=refs, headers=h)
    assert a.status_code == b.status_code == 202 and a.json()["id"] == b.json()["id"]
    assert len(client.get("/api/jobs").json()) == 1
    c = client.post("/api/jobs", json={**refs, "options": {"method": "fixed-depth"}}, headers=h)
    assert c.status_code == 409
    d = client.post("/api/jobs", json=refs, headers={"Idempotency-Key": "req-43"})
    assert d.json()["id"] != a.json()["id"]


def test_cancel_and_retry(client: TestClient, refs: dict[str, str]) -> None:
    jid = client.post("/api/jobs", json=refs).json()["id"]
    assert client.post(f"/api/jobs/{jid}/retry").status_code == 409  # queued: nothing to retry
    r = client.post(f"/api/jobs/{jid}/cancel")
    assert r.status_code == 200 and r.json()["state"] == "cancelled" and r.json()["finished_at"]
    assert client.post(f"/api/jobs/{jid}/cancel").json()["state"] == "cancelled"
    r = client.post(f"/api/jobs/{jid}/retry")
    assert r.status_code == 200 and r.json()["state"] == "queued" and r.json()["attempts"] == 0
    assert client.post("/api/jobs/" + "0" * 32 + "/cancel").status_code == 404


def test_result_and_csv(app: Any, client: TestClient, refs: dict[str, str]) -> None:
    jid = client.post("/api/jobs", json=refs).json()["id"]
    r = client.get(f"/api/jobs/{jid}/result")
    assert r.status_code == 409 and "queued" in r.json()["detail"]
    assert client.get(f"/api/jobs/{jid}/shots.csv").status_code == 409
    assert run_one_job(app, n_shots=3) == jid
    job = client.get(f"/api/jobs/{jid}").json()
    assert job["state"] == "succeeded" and job["progress"] == 1.0 and job["attempts"] == 1
    assert [a["outcome"] for a in job["attempt_log"]] == ["succeeded"]
    doc = client.get(f"/api/jobs/{jid}/result").json()
    assert doc["schema"] == "monoshot.result/1" and len(doc["shots"]) == 3
    r = client.get(f"/api/jobs/{jid}/shots.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == 3
    assert [float(x["speed_mps"]) for x in rows] == [7.0, 8.0, 9.0]
    assert float(rows[1]["release_time_s"]) == pytest.approx(1.1)
    assert float(rows[0]["speed_unc_mps"]) == pytest.approx(0.05)
    assert float(rows[2]["release_height_m"]) == pytest.approx(1.92)
    # make or miss and the rim-plane figures, from the result document's shots
    assert (rows[0]["outcome"], rows[0]["outcome_kind"]) == ("make", "swish")
    assert float(rows[0]["rim_depth_m"]) == pytest.approx(0.05) and float(rows[0]["rim_left_right_m"]) == -0.02
    assert rows[1]["outcome"] == "" and rows[1]["rim_depth_m"] == ""
    shots = client.get("/api/shots", params={"video_id": refs["video_id"]}).json()
    assert len(shots) == 3 and {s["job_id"] for s in shots} == {jid}
    assert len(client.get("/api/shots", params={"player": "Ann"}).json()) == 3
    assert client.get("/api/shots", params={"player": "Bob"}).json() == []
    assert len(client.get("/api/shots", params={"calibration_id": refs["calibration_id"]}).json()) == 3
    assert client.get("/api/jobs/" + "0" * 32 + "/result").status_code == 404


def test_batch_counts(app: Any, client: TestClient, refs: dict[str, str]) -> None:
    r = client.post("/api/batches", json={"items": [refs] * 5})
    assert r.status_code == 202, r.text
    batch = r.json()
    assert len(batch["job_ids"]) == 5 and len(set(batch["job_ids"])) == 5
    assert r.headers["location"] == f"/api/batches/{batch['id']}"
    run_one_job(app, n_shots=1)
    client.post(f"/api/jobs/{batch['job_ids'][4]}/cancel")
    got = client.get(f"/api/batches/{batch['id']}").json()
    assert got["counts"]["queued"] == 3 and got["counts"]["succeeded"] == 1 and got["counts"]["cancelled"] == 1
    assert got["counts"]["running"] == 0 and got["done"] is False and got["item_count"] == 5
    assert got["job_ids"] == batch["job_ids"]  # submission order
    assert len(client.get("/api/jobs", params={"batch_id": batch["id"]}).json()) == 5


def test_batch_validation_is_all_or_nothing(client: TestClient, refs: dict[str, str]) -> None:
    items = [refs] * 10 + [{**refs, "video_id": "1" * 32}]
    r = client.post("/api/batches", json={"items": items})
    assert r.status_code == 422 and "1" * 32 in r.json()["detail"]
    assert client.get("/api/jobs").json() == []
    assert client.post("/api/batches", json={"items": []}).status_code == 422


def test_batch_with_one_bad_option_is_refused_whole(client: TestClient, refs: dict[str, str]) -> None:
    items = [{**refs, "options": {"method": "fixed-depth"}}] * 7 + [{**refs, "options": {"methd": "x"}}] + [refs] * 2
    r = client.post("/api/batches", json={"items": items})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["detail"].startswith("items[7]: unknown option 'methd'; known: ")
    assert body["item"] == 7 and body["option"] == "methd" and "method" in body["known"]
    assert client.get("/api/jobs").json() == []
    items[7] = {**refs, "options": {"physics": {"cd": "abc"}}}
    r = client.post("/api/batches", json={"items": items})
    assert r.status_code == 422 and r.json()["item"] == 7 and r.json()["option"] == "physics.cd"
    assert client.get("/api/jobs").json() == []
    items[7] = {**refs, "options": {"physics": {"cd": 0.5}}}
    r = client.post("/api/batches", json={"items": items})
    assert r.status_code == 202 and len(r.json()["job_ids"]) == 10


def test_batch_500_items_fast(client: TestClient, session_factory: Any, capsys: pytest.CaptureFixture[str]) -> None:
    """500 items (50 distinct videos) accepted in one request; the time is printed for the report."""
    cid = factories.insert_calibration_row(session_factory)
    vids = [factories.insert_video_row(session_factory) for _ in range(50)]
    items = [{"video_id": vids[i % 50], "calibration_id": cid, "options": {"method": "reprojection"}}
             for i in range(500)]
    t0 = time.perf_counter()
    r = client.post("/api/batches", json={"items": items})
    elapsed = time.perf_counter() - t0
    assert r.status_code == 202, r.text
    assert len(r.json()["job_ids"]) == 500
    t0 = time.perf_counter()
    got = client.get(f"/api/batches/{r.json()['id']}").json()
    status_s = time.perf_counter() - t0
    assert got["counts"]["queued"] == 500
    with capsys.disabled():
        print(f"\n[figure] 500-item batch submit: {elapsed * 1000:.0f} ms (TestClient, SQLite); "
              f"status read {status_s * 1000:.0f} ms")
    assert elapsed < 5.0
