"""Corrupt project files given to the CLI: one line naming the file, exit 2, no traceback, nothing changed.

Every case builds its bad file in tmp_path (from one real 1 s run made once for the module, or from
scratch) and drives `sumo_bridge_cli.main.main` in-process. A corrupt cache entry is the exception: it is
recomputed, and the run it belongs to still finishes.
"""
from __future__ import annotations

import io
import json
import shutil
import sqlite3
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from planners.data.slicing import OBS_KEYS
from sumo_bridge_cli.main import main

RNG_BYTES = np.random.default_rng(22).bytes(4096)  # "random bytes", the same every run


@pytest.fixture(scope="module")
def real_run(tmp_path_factory) -> Path:
    """One real closed-loop run (1 s): its runlog.npz, fcd.xml and result.json are what cases corrupt."""
    out = tmp_path_factory.mktemp("real-run")
    assert main(["run", "--duration", "1", "--quiet", "-o", str(out)]) == 0
    (run,) = [p for p in out.iterdir() if p.is_dir()]
    return run


@dataclass
class Ctx:
    """What a case builds with: its own folder and a copy of the real run inside it."""

    tmp: Path
    real: Path

    def run_copy(self) -> Path:
        dst = self.tmp / "run"
        if not dst.exists():
            shutil.copytree(self.real, dst)
        return dst


# --- bad bytes -------------------------------------------------------------------------------

def truncated(path: Path, fraction: float = 0.5) -> bytes:
    data = path.read_bytes()
    return data[: int(len(data) * fraction)]


def bit_flipped(path: Path) -> bytes:
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    for i in range(mid, mid + 16):
        data[i] ^= 0xFF
    return bytes(data)


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def write(path: Path, data: bytes | str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


# --- run directories: runlog.npz, fcd.xml, result.json ---------------------------------------

def _run_file(name: str, make: Callable[[Path], bytes], command: str = "render") -> Callable[[Ctx], tuple]:
    """A case that replaces RUN/name with make(original) and renders or replays RUN."""

    def build(ctx: Ctx) -> tuple[list[str], Path]:
        run = ctx.run_copy()
        write(run / name, make(run / name))
        extra = ["-o", str(ctx.tmp / "out.png"), "--at", "0.5"] if command == "render" else []
        return [command, str(run), *extra, "--quiet"], run / name

    return build


def _npz_edit(edit: Callable[[dict], dict]) -> Callable[[Path], bytes]:
    """A run log that is a valid npz with other contents."""

    def make(path: Path) -> bytes:
        with np.load(path) as z:
            return npz_bytes(edit({k: z[k] for k in z.files}))

    return make


def _result_edit(edit: Callable[[dict], object]) -> Callable[[Path], bytes]:
    return lambda path: json.dumps(edit(json.loads(path.read_text()))).encode()


def _set(d: dict, keys: tuple[str, ...], value) -> dict:
    d[keys[0]] = value if len(keys) == 1 else _set(d.get(keys[0]) or {}, keys[1:], value)
    return d


RUN_CASES = {
    "runlog-truncated-render": _run_file("runlog.npz", truncated),
    "runlog-truncated-replay": _run_file("runlog.npz", truncated, "replay"),
    "runlog-bit-flipped": _run_file("runlog.npz", bit_flipped),
    "runlog-empty": _run_file("runlog.npz", lambda p: b""),
    "runlog-random-bytes-replay": _run_file("runlog.npz", lambda p: RNG_BYTES, "replay"),
    "runlog-missing-arrays": _run_file("runlog.npz", _npz_edit(lambda a: {k: a[k] for k in ("dt", "t")})),
    "runlog-wrong-shapes": _run_file("runlog.npz", _npz_edit(lambda a: {**a, "x": a["x"][:, :1]})),
    "fcd-truncated": _run_file("fcd.xml", truncated, "replay"),
    "fcd-random-bytes": _run_file("fcd.xml", lambda p: RNG_BYTES, "replay"),
    "fcd-empty": _run_file("fcd.xml", lambda p: b"", "replay"),
    "fcd-wrong-root": _run_file("fcd.xml", lambda p: b'<?xml version="1.0"?>\n<net>\n</net>\n', "replay"),
    "result-truncated-json": _run_file("result.json", truncated),
    "result-random-bytes": _run_file("result.json", lambda p: RNG_BYTES, "replay"),
    "result-json-array": _run_file("result.json", lambda p: b"[1, 2, 3]"),
    "result-wrong-net-path-type": _run_file("result.json", _result_edit(lambda r: _set(r, ("config", "net_path"), 5))),
    "result-wrong-metrics-type": _run_file("result.json", _result_edit(lambda r: _set(r, ("metrics", "collisions"),
                                                                                       "many"))),
}


# --- results stores: report DIR and batch GRID -o DIR ----------------------------------------

GRID = """name = "bad-store"
[grid]
scenarios = ["nominal"]
planners = ["idm"]
networks = ["highway-3lane"]
seeds = 1
duration = 1.0
"""


def _foreign_sqlite(path: Path) -> bytes:
    """A healthy SQLite database of someone else's schema."""
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE runs (id INTEGER PRIMARY KEY, name TEXT)")
    conn.execute("INSERT INTO runs (name) VALUES ('not ours')")
    conn.commit()
    conn.close()
    return path.read_bytes()


def _our_store(path: Path, sql: str, *params) -> bytes:
    """A store this version made, then changed with one statement."""
    from scenarios.batch.store import ResultStore

    ResultStore(path).close()
    conn = sqlite3.connect(path)
    conn.execute(sql, params)
    conn.commit()
    conn.close()
    return path.read_bytes()


def _grown(path: Path) -> Path:
    """A store of ours with enough rows to span many pages (so that half of it loses tables)."""
    from scenarios.batch.store import ResultStore

    ResultStore(path).close()
    conn = sqlite3.connect(path)
    rows = [(f"h{i}", "g", "nominal", "idm", "n", "idm", "done", "{}", "{}", json.dumps({"pad": "x" * 500}))
            for i in range(200)]
    conn.executemany("INSERT INTO runs (config_hash, grid, scenario, planner, network, traffic_model, status, "
                     "factors, config, summary) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)
    conn.commit()
    conn.close()
    return path


BAD_ROW = ("INSERT INTO runs (config_hash, grid, scenario, planner, network, traffic_model, status, factors, "
           "config, summary) VALUES ('abc', 'g', 'nominal', 'idm', 'n', 'idm', 'done', '{}', '{}', 'not json{')")


def _store_case(make: Callable[[Path], bytes], command: str = "report") -> Callable[[Ctx], tuple]:
    def build(ctx: Ctx) -> tuple[list[str], Path]:
        batch = ctx.tmp / "batch"
        store = batch / "results.sqlite"
        batch.mkdir()
        data = make(store)
        write(store, data)
        if command == "report":
            return ["report", str(batch), "--quiet"], store
        grid = write(ctx.tmp / "grid.toml", GRID)
        return ["batch", str(grid), "-o", str(batch), "--quiet"], store

    return build


STORE_CASES = {
    "store-empty-report": _store_case(lambda p: b""),
    "store-random-bytes-report": _store_case(lambda p: RNG_BYTES),
    "store-foreign-schema-report": _store_case(_foreign_sqlite),
    "store-newer-schema-report": _store_case(lambda p: _our_store(p, "UPDATE meta SET value = '99' "
                                                                     "WHERE key = 'schema_version'")),
    "store-bad-row-json-report": _store_case(lambda p: _our_store(p, BAD_ROW)),
    "store-truncated-report": _store_case(lambda p: truncated(_grown(p))),
    "store-empty-batch": _store_case(lambda p: b"", "batch"),
    "store-random-bytes-batch": _store_case(lambda p: RNG_BYTES, "batch"),
    "store-foreign-schema-batch": _store_case(_foreign_sqlite, "batch"),
}


# --- TOML files: grids, stress scenes, guidance ----------------------------------------------

def _toml_case(kind: str, data: bytes) -> Callable[[Ctx], tuple]:
    def build(ctx: Ctx) -> tuple[list[str], Path]:
        bad = write(ctx.tmp / f"bad-{kind}.toml", data)
        argv = {"grid": ["batch", str(bad), "-o", str(ctx.tmp / "b"), "--quiet"],
                "scene": ["stress", "--scenarios", str(bad), "--planner", "idm", "-o", str(ctx.tmp / "s"), "--quiet"],
                "guidance": ["stress", "--guidance", str(bad), "--planner", "diffusion-dit", "--scenarios",
                             "cut-in-straight", "-o", str(ctx.tmp / "s"), "--quiet"]}[kind]
        return argv, bad

    return build


TOML_CASES = {
    "grid-random-bytes": _toml_case("grid", RNG_BYTES),
    "grid-invalid-toml": _toml_case("grid", b'name = "x"\n[grid\nplanners = ["idm"]\n'),
    "stress-scene-random-bytes": _toml_case("scene", RNG_BYTES),
    "stress-scene-invalid-toml": _toml_case("scene", b"kind = = 3\n"),
    "guidance-invalid-utf8": _toml_case("guidance", b"[guidance]\nsampler = '\xff\xfe'\n"),
}


# --- training data and checkpoints: train, guidance-eval -------------------------------------

SAMPLE_KEYS = (*OBS_KEYS, "current", "future", "future_mask", "agent_mask")


def _data_dir(root: Path) -> Path:
    """A structurally valid data directory (two one-sample shards) that train reads up to its checkpoint."""
    root.mkdir(parents=True)
    shards = []
    for i in range(2):
        np.savez_compressed(root / f"shard-{i}.npz", **{k: np.zeros(1, np.float32) for k in SAMPLE_KEYS})
        shards.append({"file": f"shard-{i}.npz", "samples": 1})
    manifest = {"recipe": {"observation": {"lane_points": 20}, "predicted_neighbors": 10, "future_frames": 80,
                           "past_frames": 21}, "recipe_key": "synthetic", "samples": 2, "shards": shards}
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


def _checkpoint_bytes(path: Path, edit: Callable[[dict], dict] | None = None) -> bytes:
    """A tiny real checkpoint, optionally edited after saving."""
    import torch

    from planners.diffusion import checkpoint
    from planners.diffusion.encoder import ModelConfig
    from planners.diffusion.model import DiffusionModel

    model = DiffusionModel(ModelConfig(dim=16, heads=2, mixer_depth=1, fusion_depth=1, decoder_depth=1, ssds_dual=1))
    checkpoint.save(path, model, {"x": torch.zeros(1)}, {}, {"step": 0})
    if edit is not None:
        torch.save(edit(torch.load(path, weights_only=True)), path)
    return path.read_bytes()


def _with_config(blob: dict, **extra) -> dict:
    return {**blob, "model_config": json.dumps({**json.loads(blob["model_config"]), **extra})}


def _wrong_shape(blob: dict) -> dict:
    import torch

    weights = dict(blob["weights"])
    weights[next(iter(weights))] = torch.zeros(3, 3, 3)
    return {**blob, "weights": weights}


def _checkpoint_case(make: Callable[[Path], bytes], how: str = "init") -> Callable[[Ctx], tuple]:
    def build(ctx: Ctx) -> tuple[list[str], Path]:
        data = _data_dir(ctx.tmp / "data")
        out = ctx.tmp / "train"
        bad = out / "checkpoint.pt" if how == "resume" else ctx.tmp / "bad.pt"
        out.mkdir()
        write(bad, make(ctx.tmp / "scratch.pt"))
        if how == "eval":
            return ["guidance-eval", "--data", str(data), "--weights", str(bad), "-o", str(ctx.tmp / "ge"),
                    "--scenes", "1", "--quiet"], bad
        init = ["--init", str(bad)] if how == "init" else []
        return ["train", "--data", str(data), "-o", str(out), "--steps", "1", "--dim", "16", *init, "--quiet"], bad

    return build


def _data_case(name: str, make: Callable[[Path], bytes]) -> Callable[[Ctx], tuple]:
    def build(ctx: Ctx) -> tuple[list[str], Path]:
        data = _data_dir(ctx.tmp / "data")
        write(data / name, make(data / name))
        return ["train", "--data", str(data), "-o", str(ctx.tmp / "train"), "--steps", "1", "--quiet"], data / name

    return build


MODEL_CASES = {
    "checkpoint-empty-resume": _checkpoint_case(lambda p: b"", "resume"),
    "checkpoint-random-bytes-init": _checkpoint_case(lambda p: RNG_BYTES),
    "checkpoint-truncated-init": _checkpoint_case(lambda p: _checkpoint_bytes(p)[:2000]),
    "checkpoint-no-model-config": _checkpoint_case(lambda p: _checkpoint_bytes(p, lambda b: {
        k: v for k, v in b.items() if k != "model_config"})),
    "checkpoint-unknown-config-key": _checkpoint_case(lambda p: _checkpoint_bytes(p, lambda b: _with_config(
        b, warp_drive=3))),
    "checkpoint-wrong-shapes": _checkpoint_case(lambda p: _checkpoint_bytes(p, _wrong_shape)),
    "checkpoint-export-as-resume": _checkpoint_case(lambda p: _checkpoint_bytes(p), "resume"),
    "checkpoint-empty-guidance-eval": _checkpoint_case(lambda p: b"", "eval"),
    "manifest-invalid-json": _data_case("manifest.json", lambda p: truncated(p)),
    "manifest-json-list": _data_case("manifest.json", lambda p: b"[]"),
    "shard-random-bytes": _data_case("shard-1.npz", lambda p: RNG_BYTES),
    "shard-truncated": _data_case("shard-0.npz", truncated),
    "shard-missing-arrays": _data_case("shard-0.npz", lambda p: npz_bytes({"future": np.zeros(1)})),
}


# --- nuPlan maps: convert-nuplan -------------------------------------------------------------

def _big_sqlite(path: Path) -> bytes:
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE lanes (id INTEGER PRIMARY KEY, geom BLOB)")
    conn.executemany("INSERT INTO lanes (geom) VALUES (?)", [(RNG_BYTES[:400],) for _ in range(300)])
    conn.commit()
    conn.close()
    return path.read_bytes()


def _gpkg_case(make: Callable[[Path], bytes]) -> Callable[[Ctx], tuple]:
    def build(ctx: Ctx) -> tuple[list[str], Path]:
        bad = ctx.tmp / "map.gpkg"
        write(bad, make(ctx.tmp / "scratch.sqlite"))
        return ["convert-nuplan", str(bad), "-o", str(ctx.tmp / "out.net.xml"), "--quiet"], bad

    return build


GPKG_CASES = {
    "gpkg-random-bytes": _gpkg_case(lambda p: RNG_BYTES),
    "gpkg-empty": _gpkg_case(lambda p: b""),
    "gpkg-truncated-sqlite": _gpkg_case(lambda p: _big_sqlite(p)[:20000]),
    "gpkg-sqlite-not-a-map": _gpkg_case(_foreign_sqlite),
}

CASES = {**RUN_CASES, **STORE_CASES, **TOML_CASES, **MODEL_CASES, **GPKG_CASES}


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_file_is_one_line_naming_it(case, tmp_path, real_run, capsys):
    argv, bad = CASES[case](Ctx(tmp_path, real_run))
    before = snapshot(tmp_path)
    capsys.readouterr()
    with warnings.catch_warnings(record=True) as caught:  # a warning would be one more stderr line
        warnings.simplefilter("always")
        rc = main(argv)
    cap = capsys.readouterr()
    shown = [w for w in caught if not issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning,
                                                              ImportWarning, ResourceWarning))]
    assert not shown, [str(w.message) for w in shown]
    lines = [line for line in cap.err.splitlines() if line.strip()]
    assert rc == 2, (rc, cap.err)
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("sumo-bridge: error: ") and (str(bad) in lines[0] or bad.name in lines[0]), lines[0]
    assert "Traceback" not in cap.out + cap.err
    after = snapshot(tmp_path)
    assert {k: v for k, v in after.items() if k in before} == before  # nothing that was there changed or went


def test_corrupt_expert_cache_entry_is_recomputed(tmp_path, real_run, capsys):
    """`run` with a corrupt expert-path cache entry warns, recomputes it and still writes result.json."""
    from networks.cache import cache_root
    from scenarios.scene_config import SceneConfig
    from scenarios.rollout import ROLLOUT_VERSION
    from scenarios.scene import prepare_scene

    scenario = json.loads((real_run / "result.json").read_text())["config"]["scenario"]
    entry = cache_root() / "experts" / f"{prepare_scene(SceneConfig(**scenario)).key()}-v{ROLLOUT_VERSION}.npy"
    assert entry.is_file()  # the module's run cached it under $SUMO_BRIDGE_CACHE (tests/conftest.py)
    entry.write_bytes(truncated(entry))
    capsys.readouterr()
    assert main(["run", "--duration", "1", "--quiet", "-o", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "expert cache entry" in err and "recomputing" in err and "Traceback" not in err
    (run,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert (run / "result.json").is_file()
    assert np.load(entry).shape[1] == 2  # the entry is whole again


def test_corrupt_scene_rollout_is_removed_for_recompute(tmp_path, real_run, capsys):
    """The batch's scene rollout cache: a truncated rollout.npz is not usable, and is removed with a warning."""
    from scenarios.rollout import LOG_FILE, Rollout

    good, bad = tmp_path / "good", tmp_path / "bad"
    for d in (good, bad):
        d.mkdir()
        shutil.copy(real_run / "runlog.npz", d / LOG_FILE)
    write(bad / LOG_FILE, truncated(bad / LOG_FILE))
    assert Rollout.usable(good) and (good / LOG_FILE).is_file()
    assert not Rollout.usable(bad) and not (bad / LOG_FILE).exists()
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "recomputing" in err and str(bad / LOG_FILE) in err


# --- networks: a corrupt cache entry is rebuilt, a corrupt file of the user's is one line ---------

def _damaged(kind: str, path: Path) -> bytes:
    data = path.read_bytes()
    return {"empty": b"", "truncated-early": data[:200], "truncated-mid": truncated(path),
            "truncated-late": data[:-20], "bit-flipped": bit_flipped(path), "random-bytes": RNG_BYTES}[kind]


DAMAGE = ["empty", "truncated-early", "truncated-mid", "truncated-late", "bit-flipped", "random-bytes"]


def _net_case(kind: str) -> Callable[[Ctx], tuple]:
    def build(ctx: Ctx) -> tuple[list[str], Path]:
        net = Path(json.loads((ctx.real / "result.json").read_text())["config"]["net_path"])
        bad = write(ctx.tmp / "my.net.xml", _damaged(kind, net))
        return ["run", "--network", str(bad), "--duration", "1", "--quiet", "-o", str(ctx.tmp / "out")], bad

    return build


NET_CASES = {f"net-{kind}": _net_case(kind) for kind in DAMAGE}


@pytest.mark.parametrize("case", list(NET_CASES))
def test_a_corrupt_network_file_is_one_line_naming_it(case, tmp_path, real_run, capsys):
    argv, bad = NET_CASES[case](Ctx(tmp_path, real_run))
    capsys.readouterr()
    rc = main(argv)
    cap = capsys.readouterr()
    lines = [line for line in cap.err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and str(bad) in lines[0], cap.err
    assert lines[0].startswith("sumo-bridge: error: ") and "Traceback" not in cap.out + cap.err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize("legacy", [False, True], ids=["recorded", "earlier-version-entry"])
@pytest.mark.parametrize("kind", DAMAGE)
def test_a_corrupt_network_cache_entry_is_rebuilt_with_one_warning(kind, legacy, capsys):
    """Whatever happened to a cached network (an entry of an earlier version, without the record of what was
    built, included), the next use rebuilds it and says so on one line."""
    from networks.highway import HighwayParams
    from networks.lanemap import LaneMap

    params = HighwayParams(lanes=2, length=200.0)
    net = params.build()
    entry = net.parent
    if legacy:
        meta = json.loads((entry / "params.json").read_text())
        meta.pop("files")
        (entry / "params.json").write_text(json.dumps(meta))
    write(net, _damaged(kind, net))
    capsys.readouterr()
    assert params.build() == net
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("sumo-bridge: warning: network cache entry") and \
        str(entry) in lines[0] and "rebuilding it" in lines[0], lines
    assert LaneMap.from_net(net).n_lanes > 0
    assert "files" in json.loads((entry / "params.json").read_text())  # the record of what was built
    params.build()
    assert not capsys.readouterr().err  # whole again: no second warning


def test_a_run_on_a_truncated_cached_network_rebuilds_it_and_finishes(tmp_path, real_run, capsys):
    net = Path(json.loads((real_run / "result.json").read_text())["config"]["net_path"])
    write(net, truncated(net))
    capsys.readouterr()
    assert main(["run", "--duration", "1", "--quiet", "-o", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "network cache entry" in err and "rebuilding it" in err and "Traceback" not in err, err
    (run,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert (run / "result.json").is_file()


@pytest.mark.parametrize("command", ["replay", "export", "render"])
def test_a_result_without_a_network_path_says_so(command, tmp_path, real_run, capsys):
    run = Ctx(tmp_path, real_run).run_copy()
    write(run / "result.json", _result_edit(lambda r: _set(r, ("config", "net_path"), ""))(run / "result.json"))
    extra = {"replay": [], "export": ["-o", str(tmp_path / "x")], "render": ["-o", str(tmp_path / "x.png")]}[command]
    capsys.readouterr()
    assert main([command, str(run), *extra]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and "has no network path (config.net_path is empty)" in lines[0], lines
    assert str(run / "result.json") in lines[0] and " . " not in lines[0]
