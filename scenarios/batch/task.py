"""What travels between the driver and a worker: a task out, a record back (both picklable)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .inputs import JobInputs

SCENE, JOB = "scene", "job"


@dataclass
class RunTask:
    """Everything a worker needs for one task: every file it reads by content (`inputs`), never by the
    driver's path; run_dir and scene_dir are the driver's, for the local pool only.

    Two stages: a SCENE task computes a scene's nominal rollout (config_hash is the scene key, its
    directory the rollout); a JOB runs a planner in a scene, given that rollout (scene_key).
    """

    config_hash: str
    scenario: str
    planner: str
    params: dict
    traffic: dict  # {"model": ..., "overrides": {...}}
    inputs: JobInputs  # the network, route files, checkpoints and guidance file, by sha256
    timeout_s: float
    run_dir: str | None = None  # where the task's files go; the local pool writes there directly
    stage: str = JOB
    scene_key: str | None = None  # a job's scene rollout
    scene_dir: str | None = None  # ... its directory on the driver (the local pool reads it there)
    stress: dict | None = None  # StressScenario.to_dict() of a stress job
    plan_timeout_s: float | None = None  # budget per call into the ego planner (None: sumo_bridge's default)
    adversary_timeout_s: float | None = None  # ... into a stress job's adversary model


@dataclass
class RunRecord:
    """The outcome of one run, as the store keeps it."""

    config_hash: str
    status: str  # "done", "skipped" (a stress scene without a candidate) or "failed"
    error_kind: str | None = None  # sumo, planner, timeout, worker, error
    error: str | None = None  # one line: exception type and message
    summary: dict = field(default_factory=dict)  # flat metrics and run facts
    run_dir: str | None = None
    started_at: float = 0.0
    finished_at: float = 0.0
    wall_s: float = 0.0
    worker: str = ""
    detail: str | None = None  # the traceback of a failure
    versions: dict = field(default_factory=dict)  # of the worker that ran it
    files: dict[str, bytes] | None = None  # run directory contents (Ray: shipped back to the driver)

    @property
    def ok(self) -> bool:
        return self.status != "failed"


def summarise(result: dict) -> dict[str, Any]:
    """The numbers of one result.json worth a column: score, its parts, collisions, facts."""
    m = result.get("metrics", {})
    out: dict[str, Any] = {
        "score": m.get("score"),
        "collisions": len(m.get("collisions", [])),
        "at_fault_collisions": len(m.get("at_fault_collisions", [])),
        "min_ttc": m.get("min_ttc"),
        "ego_progress_m": m.get("ego_progress_m"),
        "expert_progress_m": m.get("expert_progress_m"),
        "ego_straddling_frames": m.get("ego_straddling_frames"),
    }
    out.update({f"x.{k}": v for k, v in m.get("multipliers", {}).items()})
    out.update({f"w.{k}": v for k, v in m.get("weighted", {}).items()})
    out.update({"end_reason": result.get("end_reason"), "duration_s": result.get("duration_s"),
                "num_vehicles": result.get("num_vehicles"), "planner_faults": result.get("planner_faults"),
                "sim_wall_s": result.get("wall_time_s")})
    timings = result.get("timings_ms_per_step", {}) or {}
    out.update({f"ms.{k}": v for k, v in timings.items() if not k.endswith("_per_call")})
    return out
