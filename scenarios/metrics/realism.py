"""Realism deviation (CTG's): how far an agent's driving statistics are from nominal traffic.

CTG: Zhong et al., Guided Conditional Diffusion for Controllable Traffic Simulation (ICRA 2023).

A guided adversary can reach a collision by driving in ways no driver would; this number says how much.

Definition reported here (CTG's, not SafeSim's):
  * signals from finite differences of the box-centre positions sampled every 0.5 s (from each agent's
    first present frame): speed |dp|/0.5 (m/s); the acceleration vector dv/0.5 split along the recorded
    heading into longitudinal and lateral (left +) acceleration (m/s^2); longitudinal jerk d(a_lon)/0.5
    (m/s^3). Agents whose speed at their first present frame is below 0.5 m/s are excluded.
  * samples pooled over the chosen agents into normalised 20-bin histograms on fixed ranges: accelerations
    -2..2 m/s^2, jerk -1..1 m/s^3, speed 0..40 m/s; values outside a range are clipped into its end bins
    (so a hard brake at -6 m/s^2 counts as -2, the histogram's mass is never lost).
  * the reference (`reference_histograms`): the background vehicles of a nominal run, all of them or (with
    `radius`, as the stress bench uses) those that start within `radius` of the ego. The local one compares
    like with like: lateral acceleration on a bend is v^2 / R, so vehicles spread over a whole S-curve average
    to ~0 m/s^2 while any vehicle on the ego's bend, driven by SUMO or not, shows ~0.5.
  * per term the Wasserstein-1 distance between the agent and reference histograms on the same bins,
    sum |CDF_1 - CDF_2| * bin width, in the signal's units; `mean` (the headline, as CTG's code) averages
    acc_lon, acc_lat and jerk, `mean_with_speed` adds speed (as the paper's text lists it).
  * the adversary is scored over its controlled window only (`controlled_window`: takeover to release,
    or the run's end), never over the frames SUMO drove it, and against references that leave its own
    nominal track out: a vehicle is never scored against a reference that contains it.
  * the noise floor (`realism_floor`): a 10 s histogram of one vehicle is noisy, so beside each figure
    stands the same statistic for the nominal run's own SUMO vehicles, each over a window of the same
    length (its first frames) against the same reference less itself (leave-one-out), averaged. An
    adversary at its floor drives as realistically as SUMO's vehicles look to this measure.
  * over a set of scenes two aggregates: the mean of the per-scene deviations (each scene's adversary, some
    28 samples, against that scene's nominal run: the stricter one, a short sample's histogram is itself
    noisy), and the pooled deviation (`pooled_deviation`: the scene-averaged adversary histogram against the
    scene-averaged reference, a dataset-level distance between distributions).
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from networks.errors import UserError
from sumo_bridge.frames import rotate_into
from sumo_bridge.runlog import ROLE_ADVERSARY, ROLE_BACKGROUND, RunLog

from ._common import agent_valid

SAMPLE_DT = 0.5  # s between the positions that are differenced
MIN_START_SPEED = 0.5  # m/s; slower starters are excluded
BINS = 20
RANGES = {"acc_lon": (-2.0, 2.0), "acc_lat": (-2.0, 2.0), "jerk": (-1.0, 1.0), "speed": (0.0, 40.0)}
HEADLINE = ("acc_lon", "acc_lat", "jerk")
_ROUND = 6  # decimals kept before binning: float noise must not flip a value across a bin edge (0 is one)


def _agent_indices(log: RunLog, agents) -> np.ndarray:
    idx = np.asarray(agents).reshape(-1)
    if idx.dtype == bool:
        if idx.size != len(log.agent_ids):
            raise UserError(f"agent mask has {idx.size} entries, the run log has {len(log.agent_ids)} agents")
        idx = np.flatnonzero(idx)
    idx = idx.astype(int)
    if idx.size and (idx.min() < 0 or idx.max() >= len(log.agent_ids)):
        raise UserError(f"agent index out of range 0..{len(log.agent_ids) - 1}")
    return idx


def _valid(log: RunLog, frames: tuple[int, int] | None) -> np.ndarray:
    """[T, N] present, and inside the frame window [start, stop) when one is given."""
    valid = agent_valid(log)
    if frames is not None:
        keep = np.zeros(log.num_steps, bool)
        keep[max(0, frames[0]):max(0, frames[1])] = True
        valid &= keep[:, None]
    return valid


def signals(log: RunLog, agents: np.ndarray, frames: tuple[int, int] | None = None) -> dict[str, np.ndarray]:
    """Pooled samples {acc_lon, acc_lat, jerk, speed} of the agents (indices or [N] mask), finite values only,
    from the frames [start, stop) of `frames` when given; slow starters excluded (module docstring)."""
    idx = _agent_indices(log, agents)
    valid = _valid(log, frames)
    first = valid[:, idx].argmax(0)
    v0 = log.speed[first, idx]
    idx = idx[valid[:, idx].any(0) & np.isfinite(v0) & (v0 >= MIN_START_SPEED)]
    k = int(round(SAMPLE_DT / log.dt))
    if k < 1 or not np.isclose(k * log.dt, SAMPLE_DT, rtol=1e-3):
        raise UserError(f"run log step {log.dt} s does not divide the {SAMPLE_DT} s sampling interval")
    empty = {name: np.zeros(0) for name in RANGES}
    if idx.size == 0:
        return empty
    T = log.num_steps
    first = valid[:, idx].argmax(0)
    rows = first[None, :] + k * np.arange(-(-T // k))[:, None]  # [M, A] frames every 0.5 s from each start
    inside = rows < T
    rows = np.minimum(rows, T - 1)
    inside &= np.take_along_axis(valid[:, idx], rows, 0)
    take = lambda a: np.where(inside, np.take_along_axis(a[:, idx], rows, 0), np.nan)  # noqa: E731
    x, y, h = take(log.x), take(log.y), take(log.heading)
    vx, vy = np.diff(x, axis=0) / SAMPLE_DT, np.diff(y, axis=0) / SAMPLE_DT  # [M-1, A], between samples
    ax, ay = np.diff(vx, axis=0) / SAMPLE_DT, np.diff(vy, axis=0) / SAMPLE_DT  # [M-2, A], at samples 1..M-2
    acc_lon, acc_lat = rotate_into(ax, ay, np.cos(h[1:-1]), np.sin(h[1:-1]))  # in the heading's frame
    out = {"acc_lon": acc_lon, "acc_lat": acc_lat, "jerk": np.diff(acc_lon, axis=0) / SAMPLE_DT,
           "speed": np.hypot(vx, vy)}
    return {name: v[np.isfinite(v)].ravel() for name, v in out.items()}


def counts(sig: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """[20] sample counts per signal on the fixed ranges, values outside clipped into the end bins and rounded
    to 1e-6 (steady driving gives accelerations of +-1e-15 around the edge at 0). Counts, not shares, so a
    reference can drop one vehicle's samples (leave-one-out)."""
    out = {}
    for name, (lo, hi) in RANGES.items():
        v = np.asarray(sig.get(name, np.zeros(0)), float)
        v = np.round(np.clip(v[np.isfinite(v)], lo, hi), _ROUND) + 0.0  # + 0.0: -0.0 -> 0.0
        out[name] = np.histogram(v, bins=BINS, range=(lo, hi))[0].astype(float)
    return out


def normalise(c: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Counts as shares; a signal without samples gives NaNs (its distance is then undefined, not 0)."""
    return {name: v / v.sum() if v.sum() > 0 else np.full(BINS, np.nan) for name, v in c.items()}


def histograms(sig: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Normalised [20] histograms on the fixed ranges (see `counts`)."""
    return normalise(counts(sig))


def wasserstein_hist(p: np.ndarray, q: np.ndarray, width: float) -> float:
    """W1 between two normalised histograms on the same bins: sum |CDF_p - CDF_q| * bin width."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    if p.shape != q.shape:
        raise UserError(f"histograms of different sizes: {p.shape} vs {q.shape}")
    return float(np.sum(np.abs(np.cumsum(p) - np.cumsum(q))) * width)


def realism_deviation(agent_hist: dict[str, np.ndarray], ref_hist: dict[str, np.ndarray]) -> dict[str, float]:
    """Per-term W1 distances {acc_lon, acc_lat, jerk, speed} plus `mean` (without speed) and `mean_with_speed`."""
    out = {}
    for name, (lo, hi) in RANGES.items():
        if name not in agent_hist or name not in ref_hist:
            raise UserError(f"histogram {name!r} missing; expected {', '.join(RANGES)}")
        out[name] = wasserstein_hist(agent_hist[name], ref_hist[name], (hi - lo) / BINS)
    out["mean"] = float(np.mean([out[n] for n in HEADLINE]))
    out["mean_with_speed"] = float(np.mean([out[n] for n in RANGES]))
    return out


def near_ego(log: RunLog, radius: float, roles: tuple[int, ...] = (ROLE_BACKGROUND,)) -> np.ndarray:
    """[N] mask: agents with one of `roles` within `radius` m of the ego at their first present frame - the
    traffic that drives the same stretch of road as the ego (and its adversary) during the run."""
    valid = agent_valid(log)
    first = valid.argmax(0)
    cols = np.arange(len(log.agent_ids))
    e = log.ego_index
    with np.errstate(invalid="ignore"):
        d = np.hypot(log.x[first, cols] - log.x[first, e], log.y[first, cols] - log.y[first, e])
    return np.isin(log.role, roles) & valid.any(0) & (d <= radius)


def reference_mask(log: RunLog, roles: tuple[int, ...] = (ROLE_BACKGROUND,), radius: float | None = None,
                   exclude: Iterable[str] = ()) -> np.ndarray:
    """[N] the reference's vehicles: `roles` (all, or with `radius` those starting near the ego), less `exclude`."""
    mask = np.isin(log.role, roles) if radius is None else near_ego(log, radius, roles)
    return mask & ~np.isin(log.agent_ids.astype(str), list(exclude))


def reference_histograms(logs: Iterable[RunLog], roles: tuple[int, ...] = (ROLE_BACKGROUND,),
                         radius: float | None = None, exclude: Iterable[str] = ()) -> dict[str, np.ndarray]:
    """Nominal-driving reference: the signals of every agent with one of `roles` in every log, pooled;
    with `radius`, only those that start within it of the ego (`near_ego`); vehicles in `exclude` (ids)
    left out - the adversary's own nominal track, so it is not scored against itself."""
    exclude = list(exclude)
    pooled: dict[str, list[np.ndarray]] = {name: [] for name in RANGES}
    for log in logs:
        sig = signals(log, reference_mask(log, roles, radius, exclude))
        for name in RANGES:
            pooled[name].append(sig[name])
    return histograms({name: np.concatenate(v) if v else np.zeros(0) for name, v in pooled.items()})


def controlled_window(log: RunLog) -> tuple[int, int] | None:
    """[start, stop) frames the model drove the adversary: its takeover to its release (or the run's end);
    None when it was never taken over."""
    take = [e["t"] for e in log.events if e.get("kind") == "adversary_takeover"]
    if not take:
        return None
    release = [e["t"] for e in log.events if e.get("kind") == "adversary_release"]
    start = int(round(take[0] / log.dt))
    stop = int(round(release[0] / log.dt)) if release else log.num_steps
    return start, min(max(stop, start), log.num_steps)


def realism_floor(log: RunLog, frames: int, roles: tuple[int, ...] = (ROLE_BACKGROUND,),
                  radius: float | None = None) -> dict[str, float]:
    """The noise floor for a window of `frames` steps: each reference vehicle of `log` present for that long,
    over its first `frames` frames, against the reference less itself (leave-one-out); per-term deviations
    averaged over those vehicles, `vehicles` how many. NaNs when none qualifies."""
    mask = reference_mask(log, roles, radius)
    idx = np.flatnonzero(mask)
    whole = {i: counts(signals(log, [i])) for i in idx}
    total = {name: sum((c[name] for c in whole.values()), np.zeros(BINS)) for name in RANGES}
    valid = agent_valid(log)
    first = valid.argmax(0)
    devs = []
    for i in idx:
        lo = int(first[i])
        if frames < 1 or lo + frames > log.num_steps or not valid[lo:lo + frames, i].all():
            continue
        own = histograms(signals(log, [i], (lo, lo + frames)))
        rest = normalise({name: total[name] - whole[i][name] for name in RANGES})
        if all(np.isfinite(own[n]).all() for n in HEADLINE) and all(np.isfinite(rest[n]).all() for n in HEADLINE):
            devs.append(realism_deviation(own, rest))
    keys = [*RANGES, "mean", "mean_with_speed"]
    out = {k: float(np.nanmean([d[k] for d in devs])) if devs else float("nan") for k in keys}
    out["vehicles"] = len(devs)
    return out


def adversary_histograms(log: RunLog, agents: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The adversary's normalised histograms over its controlled window (NaNs if never taken over); or those
    of `agents` over their whole tracks."""
    if agents is not None:
        return histograms(signals(log, agents))
    window = controlled_window(log)
    if window is None:
        return histograms({})
    return histograms(signals(log, log.role == ROLE_ADVERSARY, window))


def adversary_realism(log: RunLog, ref_hist: dict[str, np.ndarray], agents: np.ndarray | None = None) -> dict[str, float]:
    """Realism deviation of the adversary (controlled window) or of `agents` of one run against a reference."""
    return realism_deviation(adversary_histograms(log, agents), ref_hist)


def pooled_deviation(pairs: Iterable[tuple[dict, dict]]) -> dict[str, float]:
    """Realism deviation of the scene-averaged adversary histograms against the scene-averaged references;
    `pairs`: (adversary, reference) histograms per scene (lists or arrays); scenes whose histogram of a term
    is undefined (NaN) leave that term out. NaNs when no scene has the term."""
    pairs = list(pairs)
    adv, ref = {}, {}
    for name in RANGES:
        both = [(np.asarray(a[name], float), np.asarray(r[name], float)) for a, r in pairs]
        both = [(a, r) for a, r in both if np.isfinite(a).all() and np.isfinite(r).all()]
        adv[name] = np.mean([a for a, _ in both], 0) if both else np.full(BINS, np.nan)
        ref[name] = np.mean([r for _, r in both], 0) if both else np.full(BINS, np.nan)
    return realism_deviation(adv, ref)
