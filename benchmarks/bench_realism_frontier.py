"""The frontier of failure rate against realism: per kind and per adversary setting, how often the ego is at
fault (the adversary not) and how realistic the adversary drove in those failing runs.

Run: python benchmarks/bench_realism_frontier.py [--planners diffusion-dit,diffusion-ssds] [--kinds combined,...]
        [--seeds 10] [--variant NAME:KEY=VALUE;KEY=VALUE ...] [--variants library,unguided,...] [-o OUT] [--plot F]
Each variant is the library's scenes of those kinds with some keys of their scene files replaced (a dotted
path into the TOML: `guidance.dps.lr=0.15`, `guidance.energy.0.decel=3.0`, `adversary.replan_every=1`,
`guidance.sampler=none`; a value `-` deletes the key; `combined@KEY=VALUE` changes scenes of one kind only), written to OUT/scenes-NAME/ and run as one batch with the
same seeds, planners and weights as every other variant of this invocation. The built-in variants (VARIANTS)
are a sweep of guidance strength and the unguided prior; `--variant` adds more.

Printed per kind and variant: Adv runs, the share with an ego-at-fault failure (adversary not at fault), the
adversary at fault, the adversary's realism in the failing runs (median, quartiles, share within 0.38; the median
with speed, the paper's set, beside; and against the same scene's traffic under `--human`, a car-following model
with driver imperfection, its median and share within 0.38) and in all Adv runs (median), the realistic failures (within 0.38) and what they cost: realistic failures per
core-hour, core-hours being the sum of the jobs' wall seconds (each job holds one core; rollouts shared by all
variants are left out). `--plot` draws the frontier (failure share against the failing runs' median realism).
"""
from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
import tomli_w

from networks.files import load_toml
from scenarios.batch import BatchOptions, parse_grid, plan, run_batch
from scenarios.batch.store import ResultStore
from scenarios.stress.spec import library_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_stress import PLAN, REALISTIC, KINDS  # noqa: E402

# name -> overrides (dotted key -> value); "library" is the shipped scenes as they are
VARIANTS: dict[str, dict[str, object]] = {
    "library": {},
    "unguided": {"guidance.sampler": "none"},
    "lr=0.15": {"guidance.dps.lr": 0.15},
    "lr=0.6": {"guidance.dps.lr": 0.6},
}


def parse_value(text: str) -> object:
    """A TOML scalar from the command line: true/false, a number, or a string; `-` deletes the key."""
    if text == "-":
        return None
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_variant(text: str) -> tuple[str, dict[str, object]]:
    name, sep, body = text.partition(":")
    if not sep or not name:
        raise SystemExit(f"--variant {text!r}: expected NAME:KEY=VALUE;KEY=VALUE")
    pairs = {}
    for item in filter(None, body.split(";")):
        key, eq, value = item.partition("=")
        if not eq:
            raise SystemExit(f"--variant {text!r}: {item!r} is not KEY=VALUE")
        pairs[key.strip()] = parse_value(value.strip())
    return name, pairs


def apply(table: dict, overrides: dict[str, object]) -> dict:
    """The scene table with dotted keys replaced (list items by index); a key set to None is deleted. A key
    whose parent is missing makes the parent table; `KIND@key` applies to scenes of that kind only."""
    out = copy.deepcopy(table)
    kind = out.get("adversary", {}).get("rule")
    for key, value in overrides.items():
        only, at, rest = key.partition("@")
        if at and only != kind:
            continue
        key = rest if at else key
        node, parts = out, key.split(".")
        for part in parts[:-1]:
            node = node[int(part)] if isinstance(node, list) else node.setdefault(part, {})
        last = parts[-1]
        if isinstance(node, list):
            node[int(last)] = value
        elif value is None:
            node.pop(last, None)
        else:
            node[last] = value
    return out


def scene_files(kinds: list[str], name: str, overrides: dict, out: Path) -> list[tuple[list[str], int]]:
    """(scene files, seeds) per kind of PLAN, the files written for this variant."""
    d = out / f"scenes-{slug(name)}"
    d.mkdir(parents=True, exist_ok=True)
    groups = []
    for names, seeds in [PLAN[KINDS[k]] for k in kinds]:
        files = []
        for scene in names:
            table = apply(load_toml(library_dir() / f"{scene}.toml", "scene file"), overrides)
            path = d / f"{scene}.toml"
            path.write_bytes(tomli_w.dumps(table).encode())
            files.append(str(path))
        groups.append((files, seeds))
    return groups


def slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)  # a batch name's characters


def run_variant(kinds, name, overrides, planners, seeds, out: Path, workers: int) -> list[dict]:
    """The variant's Adv rows: one per job (kind, realism, failure), with its job's wall seconds."""
    hashes = set()
    for files, n in scene_files(kinds, name, overrides, out):
        grid = parse_grid({"name": f"frontier-{slug(name)}",
                           "grid": {"scenarios": files, "planners": planners, "seeds": seeds or n}},
                          out / f"frontier-{slug(name)}.toml")
        run_batch(grid, BatchOptions(out=out / "store", workers=workers))
        hashes |= {p.hash for p in plan(grid)}
    with ResultStore(out / "store", create=False) as store:
        rows = [r for r in store.rows() if r["config_hash"] in hashes]
    found = []
    for r in rows:
        rec = (r.get("summary") or {}).get("record") or {}
        adv = rec.get("adv")
        item = {"kind": r["factors"].get("stress_kind"), "wall_s": r.get("wall_s") or 0.0, "adv": adv is not None,
                "network": r["network"], "params": r["config"]["params"], "run_dir": out / "store" / (r["run_dir"] or ""),
                "adversary": (rec.get("selection") or {}).get("vehicle")}
        if adv is not None:
            item["failure"] = bool(adv.get("ego_at_fault")) and not adv.get("adversary_at_fault", False)
            item["adversary_at_fault"] = bool(adv.get("adversary_at_fault", False))
            item["realism"] = (adv.get("realism") or {}).get("mean", float("nan"))
            item["realism_speed"] = (adv.get("realism") or {}).get("mean_with_speed", float("nan"))
        found.append(item)
    return found


def human_realism(rows: list[dict], model: str) -> None:
    """Each failing run's realism against the same scene's nominal traffic under another car-following model
    (`human`: e.g. krauss, whose driver imperfection sigma = 0.5 spreads accelerations as IDM's free flow does
    not), beside the headline, never in its place: the same measure, the reference rolled out afresh."""
    import dataclasses

    from scenarios.metrics import adversary_realism, reference_histograms
    from scenarios.rollout import sumo_rollout
    from scenarios.scene import prepare_scene
    from scenarios.scene_config import SceneConfig
    from scenarios.stress.runner import REFERENCE_RADIUS
    from sumo_bridge.runlog import RunLog

    refs: dict[str, object] = {}
    for r in rows:
        if not r.get("failure"):
            continue
        cfg = SceneConfig(network=r["network"], traffic_model=model, **r["params"])
        key = repr(dataclasses.astuple(cfg))
        if key not in refs:
            refs[key] = sumo_rollout(prepare_scene(cfg)).log
        log = refs[key]
        if log is None:  # no room for the ego in that traffic: no reference
            continue
        ref = reference_histograms([log], radius=REFERENCE_RADIUS, exclude=[str(r["adversary"])])
        r["realism_human"] = adversary_realism(RunLog.load(r["run_dir"] / "adv" / "runlog.npz"), ref)["mean"]


def summary(rows: list[dict]) -> dict:
    adv = [r for r in rows if r["adv"]]
    fail = [r for r in adv if r["failure"]]
    real = np.array([r["realism"] for r in fail], float)
    real = real[np.isfinite(real)]
    every = np.array([r["realism"] for r in adv], float)
    every = every[np.isfinite(every)]
    speed = np.array([r["realism_speed"] for r in fail], float)
    speed = speed[np.isfinite(speed)]
    human = np.array([r["realism_human"] for r in fail if "realism_human" in r], float)
    human = human[np.isfinite(human)]
    core_h = sum(r["wall_s"] for r in rows) / 3600.0
    realistic = int(np.sum(real <= REALISTIC))
    q = np.percentile(real, [25, 50, 75]) if real.size else [np.nan] * 3
    return {"adv_runs": len(adv), "failures": len(fail),
            "failure_pct": 100.0 * len(fail) / len(adv) if adv else np.nan,
            "adversary_at_fault_pct": 100.0 * np.mean([r["adversary_at_fault"] for r in adv]) if adv else np.nan,
            "realism_q": [float(x) for x in q], "realism_all_median": float(np.median(every)) if every.size else np.nan,
            "with_speed_median": float(np.median(speed)) if speed.size else np.nan,
            "human_median": float(np.median(human)) if human.size else np.nan,
            "human_realistic": int(np.sum(human <= REALISTIC)), "human_runs": int(human.size),
            "realistic": realistic, "realistic_share": realistic / len(fail) if fail else np.nan,
            "core_h": core_h, "per_core_h": realistic / core_h if core_h else np.nan,
            "failures_per_core_h": len(fail) / core_h if core_h else np.nan}


HEAD = (f"{'kind':<13} {'variant':<22} {'adv':>4} {'fail %':>7} {'adv@f %':>8} {'realism of failures q25/50/75':>30} "
        f"{'<=0.38':>7} {'+speed':>7} {'human':>6} {'<=0.38':>7} {'all med':>8} {'real/core-h':>12} {'fail/core-h':>12}")


def line(kind: str, name: str, s: dict) -> str:
    q = "/".join(f"{x:.2f}" for x in s["realism_q"])
    share = f"{s['realistic']}/{s['failures']}"
    return (f"{kind:<13} {name:<22} {s['adv_runs']:>4} {s['failure_pct']:>7.1f} {s['adversary_at_fault_pct']:>8.1f} "
            f"{q:>30} {share:>7} {s['with_speed_median']:>7.2f} {s['human_median']:>6.2f} "
            f"{str(s['human_realistic']) + '/' + str(s['human_runs']):>7} {s['realism_all_median']:>8.2f} {s['per_core_h']:>12.1f} "
            f"{s['failures_per_core_h']:>12.1f}")


def plot(results: dict[str, list[dict]], kinds: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for kind in kinds + ["all"]:
        pts = [(summary([r for r in rows if kind == "all" or r["kind"] == kind]), name) for name, rows in results.items()]
        pts = [(s, n) for s, n in pts if s["failures"]]
        ax.plot([s["realism_q"][1] for s, _ in pts], [s["failure_pct"] for s, _ in pts], "o-" if kind == "all" else "o:",
                label=kind)
        for s, n in pts:
            ax.annotate(n, (s["realism_q"][1], s["failure_pct"]), fontsize=7)
    ax.axvline(REALISTIC, color="grey", lw=0.8)
    ax.set_xlabel("median realism deviation of the failing runs (lower is more realistic)")
    ax.set_ylabel("Adv runs with the ego at fault, adversary not (%)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planners", default="diffusion-dit,diffusion-ssds")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--seeds", type=int, default=0, help="seeds per scene (default: the library plan's)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="built-in variants to run")
    ap.add_argument("--variant", action="append", default=[], help="NAME:KEY=VALUE;KEY=VALUE (repeatable)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("-o", "--out", default="runs/bench-frontier")
    ap.add_argument("--plot", default=None, help="write the frontier plot (PNG) here")
    ap.add_argument("--human", default="krauss", help="traffic model of the second reference for the failing runs "
                    "(default krauss: driver imperfection); 'none' for the headline reference only")
    args = ap.parse_args()
    split = lambda text: [p for p in text.split(",") if p]  # noqa: E731
    kinds, planners = split(args.kinds), split(args.planners)
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        raise SystemExit(f"unknown kind {bad[0]!r}; kinds: {', '.join(KINDS)}")
    chosen = {}
    for name in split(args.variants):
        if name not in VARIANTS:
            raise SystemExit(f"unknown variant {name!r}; built in: {', '.join(VARIANTS)}")
        chosen[name] = VARIANTS[name]
    chosen.update(parse_variant(v) for v in args.variant)
    out = Path(args.out).resolve()  # scene files are named by absolute path (the grid reads them from its own folder)
    results = {}
    tic = time.perf_counter()
    for name, overrides in chosen.items():
        results[name] = run_variant(kinds, name, overrides, planners, args.seeds, out, args.workers)
    if args.human != "none":
        for rows in results.values():
            human_realism(rows, args.human)
    print(f"\nplanners {', '.join(planners)}; realistic: realism <= {REALISTIC} over the controlled window; "
          f"{(time.perf_counter() - tic) / 60:.1f} min wall")
    print(HEAD)
    print("-" * len(HEAD))
    for kind in kinds + ["all"]:
        for name, rows in results.items():
            print(line(kind, name, summary([r for r in rows if kind == "all" or r["kind"] == kind])))
    if args.plot:
        plot(results, kinds, Path(args.plot))
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
