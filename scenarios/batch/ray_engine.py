"""The Ray engine: the same tasks as the local pool, as Ray tasks on a local instance or a cluster.

A worker on another machine cannot read the driver's disk, so each task names its files by content
(inputs.py) and gets their bytes through Ray's object store (one `ray.put` per distinct file, and per scene
rollout a job needs); the worker checks each against its sha256 and keeps it in its own node's cache. Its
configuration travels in the task, and the planner as a module name (installed there, or shipped with
the grid's `[ray] py_modules`). The run directory comes back as bytes in the record and the driver writes
it next to its store. A local instance starts with the dashboard off, no usage reporting, as many CPUs as
asked, and a guard (ray_guard.py) that removes whatever it left once the driver is gone.
"""
from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Callable

from networks.errors import UserError

from . import ray_guard
from .task import RunRecord, RunTask
from .worker import HARD_TIMEOUT_GRACE_S, execute


def run_remote(task: RunTask, scene_files: dict[str, bytes] | None, *files: bytes) -> RunRecord:
    """The Ray task body: the task's input files (`files`, in the order of `task.inputs.files()`) put in
    this node's cache, the run in a private temp dir (a job's scene rollout unpacked beside it); the
    record comes back with the run's files attached."""
    content = {f.sha256: data for f, data in zip(task.inputs.files(), files)}
    tmp = Path(tempfile.mkdtemp(prefix="sumo-bridge-run-"))
    try:
        run_dir, scene_dir = tmp / "run", None
        if scene_files is not None:
            scene_dir = tmp / "scene"
            write_run_files(scene_dir, scene_files)
        rec = execute(task, run_dir, scene_dir, content)
        if rec.ok:
            rec.files = _read_dir(run_dir)
        rec.run_dir = None
        return rec
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_run_files(run_dir: Path, files: dict[str, bytes]) -> None:
    """Put a shipped run directory in place, complete or not at all."""
    partial = run_dir.with_name(f"{run_dir.name}.partial-driver")
    shutil.rmtree(partial, ignore_errors=True)
    for rel, data in files.items():
        target = partial / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    shutil.rmtree(run_dir, ignore_errors=True)
    os.replace(partial, run_dir)


def _read_dir(directory: Path) -> dict[str, bytes]:
    return {p.relative_to(directory).as_posix(): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def _module_dirs(names: list[str]) -> list[str]:
    out = []
    for name in names:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise UserError(f"[ray] py_modules: cannot find module {name!r} to ship")
        path = Path(spec.origin)
        out.append(str(path.parent if path.name == "__init__.py" else path))
    return out


def worker_ready() -> None:
    """A Ray task that only proves a worker started and imports what every task needs."""
    from . import worker  # noqa: F401


READY_TIMEOUT_S = 180.0


def _start_guard() -> subprocess.Popen | None:
    """The lifeline of a local instance (ray_guard.py): marks what Ray starts from here on, and kills it all
    once this process closes the guard's stdin or dies. None where there is no /proc to find them by."""
    if not Path("/proc/self/environ").is_file():
        return None
    mark = f"{os.getpid()}-{uuid.uuid4().hex[:12]}"
    os.environ[ray_guard.ENV] = mark
    return subprocess.Popen([sys.executable, ray_guard.__file__, mark], stdin=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                            close_fds=True)


class RayEngine:
    # run in every Ray worker before its first task, as the pool's forkserver preloads
    setup_hook = "scenarios.batch.worker.preload"

    def __init__(self, address: str | None = None, workers: int | None = None, py_modules: list[str] | None = None):
        self.address = address
        self.workers = workers
        self.py_modules = py_modules or []
        self._started = False
        self._guard: subprocess.Popen | None = None

    def _init(self):
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        try:
            import ray
        except ImportError as err:
            raise UserError(f"--engine ray needs the ray package: {err}") from None
        if ray.is_initialized():
            return ray
        runtime_env = {"worker_process_setup_hook": self.setup_hook}
        if self.py_modules:
            runtime_env["py_modules"] = _module_dirs(self.py_modules)
        kwargs = dict(log_to_driver=False, runtime_env=runtime_env, configure_logging=False)
        try:
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                self._guard = _start_guard()
                ray.init(num_cpus=self.workers or os.cpu_count(), include_dashboard=False,
                         dashboard_host="127.0.0.1", **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as err:
            self._stop_guard()
            where = self.address or "a local instance"
            raise UserError(f"cannot start Ray on {where}: {' '.join(str(err).split())[:300]}") from None
        except BaseException:
            self._stop_guard()
            raise
        self._started = True
        return ray

    def _stop_guard(self) -> None:
        """Close the guard's lifeline and wait for it to sweep what the local instance left."""
        guard, self._guard = self._guard, None
        os.environ.pop(ray_guard.ENV, None)
        if guard is not None:
            guard.stdin.close()
            try:
                guard.wait(timeout=ray_guard.SWEEP_S + 5)
            except subprocess.TimeoutExpired:
                guard.kill()
                guard.wait()

    def run(self, tasks: list[RunTask], on_record: Callable[[RunRecord], list[RunTask] | None]) -> None:
        """Run every task; `on_record` may hand back follow-up tasks (jobs a finished scene releases)."""
        if not tasks:
            return
        ray = self._init()
        try:
            self._run(ray, tasks, on_record)
        finally:
            if self._started:
                try:
                    ray.shutdown()
                finally:
                    self._started = False
                    self._stop_guard()

    def _run(self, ray, tasks: list[RunTask], on_record: Callable[[RunRecord], list[RunTask] | None]) -> None:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_remote)
        refs: dict[str, object] = {}  # one object per distinct input file and scene rollout, shared by its tasks

        def ref(key: str, read: Callable[[], object]):
            if key not in refs:
                refs[key] = ray.put(read())
            return refs[key]

        self._check_workers(ray, self._window(ray))  # waits for a node with a CPU where there is none yet
        window = self._window(ray)  # in flight ~ running, so deadlines mean something
        queue = list(reversed(tasks))
        flight: dict[object, tuple[RunTask, float, float]] = {}
        while queue or flight:
            while queue and len(flight) < window:
                task = queue.pop()
                ship = RunTask(**{**task.__dict__, "run_dir": None, "scene_dir": None})
                files = [ref(f.sha256, f.path().read_bytes) for f in task.inputs.files()]  # the driver's copies
                scene = ref(f"scene:{task.scene_key}", lambda: _read_dir(Path(task.scene_dir))) if task.scene_dir else None
                handle = remote.remote(ship, scene, *files)
                flight[handle] = (task, time.time(), time.monotonic() + task.timeout_s + HARD_TIMEOUT_GRACE_S)
            wait_s = max(0.1, min(d for _, _, d in flight.values()) - time.monotonic())
            ready, _ = ray.wait(list(flight), num_returns=1, timeout=wait_s)
            for handle in ready:
                task, started, _ = flight.pop(handle)
                queue[:0] = reversed(on_record(self._finish(ray, handle, task, started)) or [])
            now = time.monotonic()
            for handle in [r for r, (_, _, d) in flight.items() if d < now]:
                task, started, _ = flight.pop(handle)
                ray.cancel(handle, force=True)
                queue[:0] = reversed(on_record(RunRecord(task.config_hash, "failed", "timeout",
                                    f"RunTimeout: cancelled after {task.timeout_s + HARD_TIMEOUT_GRACE_S:g} s "
                                    "(hard timeout)", started_at=started, finished_at=time.time(),
                                    wall_s=time.time() - started, worker="ray")) or [])

    def _window(self, ray) -> int:
        cpus = int(ray.cluster_resources().get("CPU", 1))
        return max(1, min(cpus, self.workers or cpus))

    @staticmethod
    def _check_workers(ray, n: int) -> None:
        """Start `n` workers before any run: one that cannot start or import sumo-bridge (not installed on a
        node, a stale editable install) would otherwise fail every run of the batch as a 'worker crash'."""
        probe = ray.remote(num_cpus=1, max_retries=0)(worker_ready)
        try:
            ray.get([probe.remote() for _ in range(n)], timeout=READY_TIMEOUT_S)
        except Exception as err:  # noqa: BLE001 - Ray wraps the cause in several error types
            raise UserError(f"Ray workers cannot start sumo-bridge ({type(err).__name__}): is it installed on every "
                            "node (pip install -e .)? The workers' logs are under /tmp/ray/session_latest/logs "
                            "on each node") from None

    @staticmethod
    def _finish(ray, ref, task: RunTask, started: float) -> RunRecord:
        try:
            rec: RunRecord = ray.get(ref)
        except Exception as err:  # the worker died or Ray lost the task: that run fails, the batch goes on
            msg = " ".join(str(err).split())[:500]
            return RunRecord(task.config_hash, "failed", "worker", f"{type(err).__name__}: {msg}",
                             started_at=started, finished_at=time.time(), wall_s=time.time() - started,
                             worker="ray")
        if rec.ok and rec.files is not None:
            write_run_files(Path(task.run_dir), rec.files)
            rec.run_dir = task.run_dir
        rec.files = None
        return rec
