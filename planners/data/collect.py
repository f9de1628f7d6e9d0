"""`sumo-bridge collect`: record simulations in parallel worker processes and write sample shards."""
from __future__ import annotations

import json
import multiprocessing as mp
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from networks.errors import UserError
from sumo_bridge.observation import ObservationBuilder

from .recipe import Recipe, SimSpec
from .record import record
from .shards import write_manifest, write_shard
from .slicing import slice_recording


def _work(job: tuple[int, SimSpec, Recipe, str]) -> dict:
    """One simulation -> one shard (runs in a worker process: libsumo allows one simulation per process)."""
    k, spec, recipe, root = job
    tic = time.perf_counter()
    rec = record(spec, recipe.warmup_s, recipe.record_s)
    builder = ObservationBuilder(rec.lanemap, recipe.observation)
    samples = slice_recording(rec.history, rec.routes, builder, recipe.past_frames, recipe.future_frames,
                              recipe.stride_frames, recipe.egos_per_time, recipe.predicted_neighbors,
                              np.random.default_rng(spec.seed))
    name = f"shard_{k:04d}.npz"
    n = write_shard(Path(root) / name, samples) if samples else 0
    return {"file": name, "samples": n, "seconds": time.perf_counter() - tic, "spec": asdict(spec)}


PARTIAL = "collect.partial.json"  # shards finished so far: an interrupted collect resumes from it


def _ignore_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: no trace per worker


def _finished(root: Path, recipe: Recipe) -> dict[str, dict]:
    """Shards an interrupted collect of the same recipe already wrote (their files present)."""
    path = root / PARTIAL
    if not path.is_file():
        return {}
    try:
        partial = json.loads(path.read_text())
        if partial.get("recipe_key") != recipe.key():
            return {}
        return {s["file"]: s for s in partial["shards"] if (root / s["file"]).is_file()}
    except (ValueError, KeyError, TypeError, AttributeError):
        return {}  # a torn progress file: those simulations run again


def collect(recipe: Recipe, out: str | Path, workers: int = 2, progress: bool = True) -> dict:
    """Record every simulation of the recipe into shards; the manifest is written once all are in, and an
    interrupted collect of the same recipe into the same directory resumes where it stopped."""
    root = Path(out)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"cannot write the data directory {root}: {err.strerror or err}")
    done = _finished(root, recipe)
    jobs = [(k, spec, recipe, str(root)) for k, spec in enumerate(recipe.sim_specs())
            if f"shard_{k:04d}.npz" not in done]
    tic = time.perf_counter()
    shards = list(done.values())
    ctx = mp.get_context("spawn")
    with ctx.Pool(max(1, workers), initializer=_ignore_sigint, maxtasksperchild=1) as pool:
        bar = tqdm(total=len(jobs) + len(done), initial=len(done), desc="collect", unit="sim", disable=not progress)
        for res in pool.imap_unordered(_work, jobs):
            shards.append(res)
            write_manifest(root, {"recipe_key": recipe.key(), "shards": shards}, PARTIAL)
            bar.update(1)
            bar.set_postfix(samples=sum(s["samples"] for s in shards))
        bar.close()
    wall = time.perf_counter() - tic
    shards.sort(key=lambda s: s["file"])
    total = sum(s["samples"] for s in shards)
    busy = sum(s["seconds"] for s in shards)
    manifest = {"recipe": recipe.to_dict(), "recipe_key": recipe.key(), "samples": total, "shards": shards,
                "wall_s": wall, "workers": workers, "samples_per_s": total / wall if wall else 0.0,
                "samples_per_s_per_core": total / busy if busy else 0.0}
    write_manifest(root, manifest)
    (root / PARTIAL).unlink(missing_ok=True)
    return manifest
