"""Re-score a batch's stored run logs with the current metric code (`sumo-bridge report DIR --rescore`).

A metric fix (scenarios.metrics.METRICS_VERSION) must not leave old numbers beside new ones: every
finished job's run logs are scored again - result.json, a stress job's record and its store row - without
simulating anything again, except the expert (the SUMO-driven ego of the nominal scene) where the batch
no longer holds its scene's rollout: that rollout is deterministic and is recomputed through the cache.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from networks.files import load_json, write_text_atomic
from networks.lanemap import LaneMap
from sumo_bridge.runlog import RunLog

from ..metrics import METRICS_VERSION, score_run
from ..scene_config import SceneConfig
from ..rollout import Rollout, cached_expert_path
from ..rundir import write_result
from ..closed_loop import RunOutcome
from .driver import SCENES_DIR
from .grid import scene_config
from .identity import config_hash
from .store import ResultStore
from .task import summarise


@dataclass
class RescoreSummary:
    rescored: int
    unchanged: int  # already scored by this metric version
    left: int  # skipped or failed rows: nothing to score

    def line(self) -> str:
        return (f"re-scored {self.rescored} job(s) with metrics v{METRICS_VERSION} "
                f"({self.unchanged} already at it, {self.left} without runs)")


class _Scorer:
    """Scores run directories; lane maps and experts are loaded once per network and scene."""

    def __init__(self, batch_dir: Path):
        self.batch_dir = batch_dir
        self._lanemaps: dict[str, LaneMap] = {}
        self._experts: dict[str, np.ndarray] = {}

    def lanemap(self, net_path: str) -> LaneMap:
        if net_path not in self._lanemaps:
            self._lanemaps[net_path] = LaneMap.from_net(net_path)
        return self._lanemaps[net_path]

    def expert(self, job_config: dict, result: dict) -> np.ndarray:
        """The batch's rollout of the job's scene, else the same rollout again (deterministic, cached)."""
        key = config_hash(scene_config(job_config))
        if key not in self._experts:
            rollout_dir = self.batch_dir / SCENES_DIR / key[:16]
            rollout = Rollout.load(rollout_dir) if Rollout.exists(rollout_dir) else None
            if rollout is not None and rollout.log is not None:
                self._experts[key] = rollout.expert_path()
            else:
                from ..scene import prepare_scene

                self._experts[key] = cached_expert_path(prepare_scene(SceneConfig(**result["config"]["scenario"])))
        return self._experts[key]

    def run(self, run_dir: Path, job_config: dict) -> RunOutcome:
        """One run directory scored again: result.json rewritten (atomically) with the new metrics."""
        result = load_json(run_dir / "result.json", "run result")
        log = RunLog.load(run_dir / "runlog.npz")
        result["metrics"] = score_run(log, self.lanemap(result["config"]["net_path"]), self.expert(job_config, result))
        result["versions"] = {**result.get("versions", {}), "metrics": str(METRICS_VERSION)}
        result.pop("schema_version", None)
        write_result(run_dir, result)
        return RunOutcome(run_dir, result, log)


def _stress_record(scorer: _Scorer, job_dir: Path, job_config: dict) -> dict:
    from ..stress.runner import stress_metrics

    record = load_json(job_dir / "record.json", "stress record")
    nominal = scorer.run(job_dir / record["no_adv"]["run"], job_config)
    adv = scorer.run(job_dir / record["adv"]["run"], job_config)
    record["no_adv"] = {"run": record["no_adv"]["run"], **stress_metrics(nominal)}
    record["adv"] = {"run": record["adv"]["run"], **stress_metrics(adv, nominal.log)}
    record["versions"] = adv.result["versions"]
    adv.result["stress"]["metrics"] = record["adv"]
    write_result(adv.run_dir, adv.result)
    write_text_atomic(job_dir / "record.json", json.dumps(record, indent=1, default=float))
    return record


def rescore(results: str | Path, force: bool = False, progress: bool = True) -> RescoreSummary:
    """Every finished job of the store at `results` scored again (those already at METRICS_VERSION only with
    `force`); the store's rows follow."""
    from ..stress.table import stress_summary

    counts = {"rescored": 0, "unchanged": 0, "left": 0}
    with ResultStore(results, create=False) as store:
        scorer = _Scorer(store.path.parent)
        rows = store.rows()
        for row in tqdm(rows, desc="re-scoring", unit="job", disable=not progress or len(rows) < 2,
                        dynamic_ncols=True):
            run_dir = store.resolve(row["run_dir"])
            stress = "stress_kind" in row["factors"]
            if row["status"] != "done" or run_dir is None or (stress and "adv" not in row["summary"]["record"]):
                counts["left"] += 1
                continue
            if not force and str((row.get("versions") or {}).get("metrics")) == str(METRICS_VERSION):
                counts["unchanged"] += 1
                continue
            if stress:
                record = _stress_record(scorer, run_dir, row["config"])
                summary, versions = stress_summary(record), record["versions"]
            else:
                outcome = scorer.run(run_dir, row["config"])
                summary, versions = summarise(outcome.result), outcome.result["versions"]
            store.rescored(row["config_hash"], summary, versions)
            counts["rescored"] += 1
    return RescoreSummary(**counts)
