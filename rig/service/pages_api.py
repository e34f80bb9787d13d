"""What the pages (rig/service/web/) read beyond the jobs API: who the token is, what the start form
may offer, the calibration history, and a job's recording in Rerun's web viewer. Read-only.

The viewer's files (HTML/JS/Wasm of the installed rerun-sdk) are served from the service's own origin
(logs.rerun_web copies them once from a viewer server bound to 127.0.0.1); a job's MCAP log is turned
into an .rrd with the layout of `rig review` on first request and kept beside the job's files.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml
from fastapi import Depends, FastAPI, HTTPException, Query
from fastapi.responses import FileResponse
from sqlalchemy import select
from sqlalchemy.orm import sessionmaker
from starlette.concurrency import run_in_threadpool

from rig.service.scheduler import Settings
from rig.service.store import Artifact, Job

CALIBRATION_ARTIFACT = "calibration.yaml"
VIEWER_TYPES = {".js": "text/javascript", ".wasm": "application/wasm", ".svg": "image/svg+xml"}
_LOCK = threading.Lock()   # one conversion or copy at a time: they are CPU- and disk-heavy, and idempotent


def add_page_routes(app: FastAPI, settings: Settings, sessions: sessionmaker, caller_of: Callable[..., Any]) -> None:
    """Register the routes (before the static mount at /, which would shadow them)."""
    Authed = Depends(caller_of)

    @app.get("/api/me", tags=["pages"])
    def me(caller: Any = Authed) -> dict[str, str]:
        """The token's name and role (the pages offer only what the role may do)."""
        return {"name": caller.name, "role": caller.role}

    @app.get("/api/choices", tags=["pages"])
    def choices(caller: Any = Authed) -> dict[str, Any]:
        """What a job may name: the service's config, the plans under its working directory, the steps."""
        from rig.commission.steps import STEPS

        return {"config": str(settings.config_path), "plans": plan_files(settings.workdir), "steps": list(STEPS),
                "targets": ["rig", "emulator", "sim"]}

    @app.get("/api/calibrations", tags=["history"])
    def calibrations(caller: Any = Authed, limit: int = Query(200, ge=1, le=2000)) -> dict[str, Any]:
        """Every commissioning job's identified values (its calibration file), oldest first."""
        with sessions() as session:
            rows = session.execute(
                select(Job, Artifact).join(Artifact, Artifact.job_id == Job.id)
                .where(Job.kind == "commission", Artifact.name == CALIBRATION_ARTIFACT)
                .order_by(Job.id.desc()).limit(limit)).all()
            items = [(job.id, job.ended_at, (job.request or {}).get("step"), (job.request or {}).get("sim", False),
                      artifact.path) for job, artifact in rows]
        from rig.service.app import _iso

        answer = []
        for job_id, ended_at, step, sim, path in reversed(items):
            values = calibration_values(settings.data_dir / path)
            if values:
                answer.append({"job": job_id, "at": _iso(ended_at), "step": step, "sim": bool(sim), "values": values})
        return {"calibrations": answer}

    def recording(job_id: int, name: str) -> Path:
        """The job's MCAP artifact NAME on disk (404 for anything else: no path leaves DATA)."""
        if not name.endswith(".mcap"):
            raise HTTPException(404, f"{name!r} is not a recording (an .mcap artifact)")
        with sessions() as session:
            if session.get(Job, job_id) is None:
                raise HTTPException(404, f"no job {job_id}")
            row = session.scalar(select(Artifact).where(Artifact.job_id == job_id, Artifact.name == name))
        data = settings.data_dir.resolve()
        source = (data / row.path).resolve() if row is not None else None
        if source is None or not source.is_relative_to(data) or not source.is_file():
            raise HTTPException(404, f"job {job_id} has no artifact {name!r}")
        return source

    @app.get("/api/jobs/{job_id}/review/{name:path}", tags=["jobs"])
    async def review(job_id: int, name: str, caller: Any = Authed) -> FileResponse:
        """The job's MCAP artifact NAME as a Rerun recording (.rrd) with the layout of `rig review`."""
        source = recording(job_id, name)
        target = settings.data_dir.resolve() / "review" / str(job_id) / (name.replace("/", "__") + ".rrd")
        try:
            await run_in_threadpool(recording_for, source, target)
        except Exception as exc:   # a damaged log: say why, keep serving
            raise HTTPException(422, f"{name}: cannot be turned into a recording ({exc})") from None
        return FileResponse(target, media_type="application/octet-stream", filename=target.name)

    @app.get("/api/jobs/{job_id}/series/{name:path}", tags=["jobs"])
    async def series(job_id: int, name: str, caller: Any = Authed,
                     points: int = Query(2000, ge=10, le=20_000)) -> dict[str, Any]:
        """The recording's cycles, evenly decimated to about `points` samples, in the live stream's
        `cycles` layout (fields, samples): the job page draws the same plots as the live view."""
        source = recording(job_id, name)
        try:
            return await run_in_threadpool(decimated_series, source, points)
        except Exception as exc:
            raise HTTPException(422, f"{name}: cannot be read ({exc})") from None

    @app.get("/viewer/{file}", include_in_schema=False)
    async def viewer(file: str) -> FileResponse:
        """Rerun's web viewer, from the rerun-sdk package (no token: static files, like the pages)."""
        from logs.rerun_web import VIEWER_FILES

        if file not in VIEWER_FILES:
            raise HTTPException(404, f"no viewer file {file!r}")
        folder = await run_in_threadpool(viewer_folder, settings.data_dir / "cache")
        path = folder / file
        if not path.is_file():
            raise HTTPException(404, f"rerun-sdk's web viewer has no {file}")
        return FileResponse(path, media_type=VIEWER_TYPES.get(path.suffix, "application/octet-stream"),
                            headers={"Cache-Control": "public, max-age=86400"})


def plan_files(workdir: Path) -> list[str]:
    folder = workdir / "plans"
    if not folder.is_dir():
        return []
    return sorted(str(p.relative_to(workdir)) for p in folder.iterdir() if p.suffix in (".yaml", ".yml") and p.is_file())


SERIES_FIELDS = ("t_s", "reference_m", "position_m", "error_m", "pressure_a_pa", "pressure_b_pa", "command_m")


def decimated_series(path: Path, points: int) -> dict[str, Any]:
    import numpy as np

    from logs.reader import read_run

    cycles = read_run(path).cycles
    n = len(cycles["t_s"])
    step = max(1, -(-n // points))
    sent, commanded = cycles["sent_a_m"], cycles["command_a_m"]
    columns = [cycles["t_s"], cycles["theta1_m"], cycles["position_m"], cycles["position_m"] - cycles["theta1_m"],
               cycles["pressure_a_pa"], cycles["pressure_b_pa"], np.where(np.isfinite(sent), sent, commanded)]
    table = np.stack([np.asarray(c, dtype=float)[::step] for c in columns], axis=1).round(7)
    samples = [[v if np.isfinite(v) else None for v in row.tolist()] for row in table]
    return {"fields": SERIES_FIELDS, "samples": samples, "cycles": n, "every": step}


def calibration_values(path: Path) -> dict[str, float]:
    """The overlay's numbers as dotted config keys (plant.mass_kg, plant.friction.coulomb_n, ...)."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return {}
    values: dict[str, float] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{prefix}{key}.")
        elif isinstance(node, (int, float)) and not isinstance(node, bool):
            values[prefix[:-1]] = float(node)

    if isinstance(data, dict):
        walk({k: v for k, v in data.items() if k != "commissioning"}, "")
    return values


def recording_for(source: Path, target: Path) -> Path:
    """Convert once (again when the log changed, e.g. a recovered one); a half-written .rrd is never served."""
    from logs.rerun_convert import save_rrd

    with _LOCK:
        if target.is_file() and target.stat().st_mtime >= source.stat().st_mtime:
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_suffix(".partial")
        save_rrd(source, partial)
        partial.replace(target)
    return target


def viewer_folder(cache: Path) -> Path:
    from logs.rerun_web import web_viewer_assets

    with _LOCK:
        return web_viewer_assets(cache)


