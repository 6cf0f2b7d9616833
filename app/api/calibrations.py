"""Calibration routes: solve and store (versioned), solve without saving, list, one."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Query
from fastapi.responses import JSONResponse, Response
from pydantic import TypeAdapter
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.api.deps import DbDep
from app.schemas import CalibrationDetailOut, CalibrationOut, PointErrorOut, SolveOut
from app.services import calibrations as svc

router = APIRouter(tags=["calibrations"])
_CALIBRATIONS = TypeAdapter(list[CalibrationOut])

_EXAMPLE = {
    "name": "gym camera A", "video_id": None, "image_size": [1920, 1080],
    "intrinsics": {"model": "pinhole", "fx": 1035.0, "fy": 1035.0, "cx": 962.0, "cy": 538.0,
                   "dist": [-0.018, 0.006, 0.0, 0.0, 0.0]},
    "points": [{"name": "lane corner near", "world": [0.0, 0.0, 0.0], "image": [412.3, 880.1]}],
}
CalibrationBody = Annotated[dict[str, Any], Body(examples=[_EXAMPLE],
                                                 description="the engine calibration JSON plus 'name' and optional 'video_id'")]


@router.post("/calibrations", status_code=201, response_model=CalibrationOut,
             responses={422: {"description": "malformed or unsolvable (the engine's message)"}})
async def create_calibration(body: CalibrationBody, db: DbDep) -> JSONResponse:
    """Solve the camera pose and store the calibration as version 1."""
    # The service ends its read before the solve, so no connection is held while it solves.
    out = await db.run(lambda session: CalibrationOut.model_validate(
        svc.to_out(svc.create_calibration(session, body=body))).model_dump(mode="json"))
    return JSONResponse(out, status_code=201, headers={"Location": f"/api/calibrations/{out['id']}"})


@router.post("/calibrations/solve", response_model=SolveOut)
async def solve_calibration(body: CalibrationBody) -> SolveOut:
    """Solve without saving (the editor re-solves on every click); adds projected points as ``overlay``."""
    _, _, data = svc.split_body(body)
    report = await run_in_threadpool(svc.solve, data, with_overlay=True)
    return SolveOut(reprojection_error_px=report["reprojection_error_px"],
                    points=[PointErrorOut(name=p["name"], error_px=p["error_px"]) for p in report["points"]],
                    camera_position_m=report["camera_position_m"], warnings=report["warnings"],
                    report=report, overlay=report.get("overlay"))


@router.get("/calibrations", response_model=list[CalibrationOut])
async def list_calibrations(db: DbDep, video_id: str | None = None, all_versions: bool = False,
                            limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                            offset: Annotated[int, Query(ge=0)] = 0) -> Response:
    """Newest first; the latest version of each calibration unless ``all_versions``."""

    def work(session: Session) -> Response:
        rows = svc.list_calibrations(session, video_id=video_id, all_versions=all_versions, limit=limit,
                                     offset=offset)
        items = [CalibrationOut.model_validate(svc.to_out(r)) for r in rows]
        return Response(_CALIBRATIONS.dump_json(items), media_type="application/json")

    return await db.run(work)


@router.get("/calibrations/{calibration_id}", response_model=CalibrationDetailOut)
async def get_calibration(calibration_id: str, db: DbDep) -> CalibrationDetailOut:
    def work(session: Session) -> CalibrationDetailOut:
        row = svc.get_calibration(session, calibration_id=calibration_id)
        return CalibrationDetailOut.model_validate(dict(svc.to_out(row), data=row.data))

    return await db.run(work)


@router.put("/calibrations/{calibration_id}", status_code=201, response_model=CalibrationOut)
async def put_calibration(calibration_id: str, body: CalibrationBody, db: DbDep) -> JSONResponse:
    """Store a NEW version (same lineage, version + 1); jobs keep the version they used."""
    out = await db.run(lambda session: CalibrationOut.model_validate(
        svc.to_out(svc.new_version(session, calibration_id=calibration_id, body=body))).model_dump(mode="json"))
    return JSONResponse(out, status_code=201, headers={"Location": f"/api/calibrations/{out['id']}"})
