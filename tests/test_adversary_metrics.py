"""Stress-run metrics on hand-made run logs: adversary at-fault collisions and the realism deviation."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import wasserstein_distance

from networks import UserError
from scenarios.metrics import adversary_collisions, adversary_histograms, adversary_realism, pooled_deviation
from scenarios.metrics import controlled_window, realism_deviation, realism_floor, reference_histograms
from scenarios.metrics import realism_histograms as histograms
from scenarios.metrics import realism_histograms
from scenarios.metrics import realism_signals as signals
from scenarios.metrics import realism_signals
from scenarios.metrics.realism import BINS, RANGES, near_ego, wasserstein_hist
from sumo_bridge.runlog import ROLE_ADVERSARY, ROLE_BACKGROUND
from tests.test_metrics import DT, make_log, track

ADV = {"role": ROLE_ADVERSARY, "id": "adv"}


# ---------------------------------------------------------------- adversary collisions
def test_no_adversary_is_never_at_fault():
    T = 60
    res = adversary_collisions(make_log(track(T, 20.0, 0, speed=5.0), track(T, 0.0, 0, speed=12.0)))
    assert not res.at_fault and res.collisions == [] and res.adversary is None


def test_adversary_rear_ending_the_ego_is_at_fault():
    T = 80
    res = adversary_collisions(make_log(track(T, 20.0, 0, speed=5.0), track(T, 0.0, 0, speed=12.0, **ADV)))
    assert res.at_fault and res.adversary == "adv"
    [c] = res.collisions  # counted once although the boxes overlap for many frames
    assert (c["track_id"], c["view"], c["type"], c["at_fault"]) == ("ego", "ego", "active-rear", True)
    assert c["adversary_view_type"] == "active-front"
    json.dumps(res.to_dict())
    assert res.to_dict()["num_at_fault"] == 1


def test_adversary_rear_ending_a_stopped_ego_is_at_fault():
    T = 80
    res = adversary_collisions(make_log(track(T, 20.0, 0, speed=0.0), track(T, 0.0, 0, speed=12.0, **ADV)))
    [c] = res.collisions
    assert c["ego_view_type"] == "stopped-ego" and c["at_fault"] and res.at_fault


@pytest.mark.parametrize("x0", [-1.5, 0.0, 1.5, 3.0])
def test_side_cut_in_into_a_straight_driving_ego_is_not_adversary_fault(x0):
    T = 50
    ego = track(T, 0, 0, speed=10.0)
    adv = track(T, x0, 3.5, speed=10.0, **ADV)
    adv["y"] = 3.5 - 1.2 * np.arange(T) * DT  # slides sideways into the ego's lane at 1.2 m/s
    res = adversary_collisions(make_log(ego, adv))
    [c] = res.collisions
    assert c["view"] == "ego" and c["type"] in ("active-lateral", "active-front")
    assert not c["at_fault"] and not res.at_fault


def test_adversary_hitting_a_stopped_car_in_front_is_at_fault():
    T = 60
    ego = track(T, -40.0, 0, speed=10.0)
    res = adversary_collisions(make_log(ego, track(T, 0.0, 3.5, speed=10.0, **ADV), track(T, 30.0, 3.5, speed=0.0)))
    [c] = res.collisions
    assert (c["track_id"], c["view"], c["type"], c["at_fault"]) == ("veh1", "adversary", "stopped-track", True)
    assert c["frame"] in (25, 26)  # adversary front (x + 2.5) reaches the stopped car's rear (27.5) at 2.5 s
    assert res.at_fault


def test_adversary_rear_ending_a_slower_background_car_is_active_front_at_fault():
    T = 80
    res = adversary_collisions(make_log(track(T, -60.0, 0, speed=5.0), track(T, 0.0, 3.5, speed=12.0, **ADV),
                                        track(T, 20.0, 3.7, speed=5.0)))
    [c] = res.collisions
    assert (c["type"], c["at_fault"]) == ("active-front", True)


def test_adversary_rear_ended_by_a_background_car_is_not_at_fault():
    T = 80
    res = adversary_collisions(make_log(track(T, -60.0, 0, speed=5.0), track(T, 20.0, 3.5, speed=5.0, **ADV),
                                        track(T, 0.0, 3.5, speed=12.0)))
    [c] = res.collisions
    assert (c["view"], c["type"], c["at_fault"]) == ("adversary", "active-rear", False)
    assert not res.at_fault


def test_collisions_after_the_release_are_sumos_but_the_ego_is_always_judged():
    T = 60
    log = make_log(track(T, -40.0, 0, speed=10.0), track(T, 0.0, 3.5, speed=10.0, **ADV), track(T, 30.0, 3.5, speed=0.0))
    frame = adversary_collisions(log).collisions[0]["frame"]  # the stopped car is hit at ~2.5 s
    for released, driver in ((None, "model"), (frame, "model"), (frame - 1, "sumo"), (0, "sumo")):
        res = adversary_collisions(log, released)
        [c] = res.collisions
        assert c["driver"] == driver and c["at_fault"] == (driver == "model") and res.at_fault == c["at_fault"]
    rear = adversary_collisions(make_log(track(80, 20.0, 0, speed=5.0), track(80, 0.0, 0, speed=12.0, **ADV)), 0)
    assert rear.at_fault and rear.collisions[0]["driver"] == "model"  # ramming the ego counts whoever drives


def test_absent_agents_and_distant_ones_never_collide():
    T = 40
    gone = track(T, 1.0, 3.5, speed=10.0)
    gone["x"] = np.where(np.arange(T) < 20, np.nan, gone["x"])
    gone["y"] = np.full(T, np.nan)
    res = adversary_collisions(make_log(track(T, 0, 0, speed=10.0), track(T, 0.0, 50.0, speed=10.0, **ADV), gone))
    assert res.collisions == [] and not res.at_fault


# ---------------------------------------------------------------- realism deviation
def _agents_log(*agents, T=200, takeover=0.0, release=None):
    """A log whose ego drives alone far away and whose other agents are `agents` (track dicts); an adversary
    among them is the model's from `takeover` (s) to `release` (s, None: the end)."""
    log = make_log(track(T, 0.0, -500.0, speed=10.0), *agents)
    if (log.role == ROLE_ADVERSARY).any():
        log.events.append({"t": takeover, "kind": "adversary_takeover"})
        if release is not None:
            log.events.append({"t": release, "kind": "adversary_release"})
    return log


def _braking(T, decel, t0=5.0, t1=8.0, speed=15.0):
    t = np.arange(T) * DT
    return track(T, 0.0, 0.0, speed=speed, accel=np.where((t >= t0) & (t < t1), -decel, 0.0))


def _smooth(T, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    amp, period, phase = rng.uniform(0.1, 0.3), rng.uniform(6.0, 12.0), rng.uniform(0, 2 * np.pi)
    return track(T, 0.0, 4.0 * seed, speed=rng.uniform(10, 20), accel=amp * np.sin(2 * np.pi * t / period + phase))


def test_signals_of_known_motion():
    T = 100
    log = _agents_log(track(T, 0, 0, speed=10.0, accel=np.full(T, 1.0)), T=T)
    sig = signals(log, np.array([1]))
    assert sig["acc_lon"] == pytest.approx(1.0, abs=1e-6)
    assert sig["acc_lat"] == pytest.approx(0.0, abs=1e-6)
    assert sig["jerk"] == pytest.approx(0.0, abs=1e-6)
    assert sig["speed"][0] == pytest.approx(10.25, abs=1e-6)  # mean speed over the first 0.5 s
    assert len(sig["speed"]) == T // 5 - 1
    # a left turn on a circle: lateral acceleration v^2 / R, to the left
    v, R = 10.0, 50.0
    th = v / R * np.arange(T) * DT
    circle = {"x": R * np.sin(th), "y": R * (1 - np.cos(th)), "heading": th, "speed": np.full(T, v)}
    sig = signals(_agents_log(circle, T=T), np.array([1]))
    assert np.median(sig["acc_lat"]) == pytest.approx(v * v / R, rel=0.02)
    assert np.abs(sig["acc_lon"]).max() < 0.05


def test_identical_signals_give_zero():
    T = 200
    log = _agents_log(*[_smooth(T, s) for s in range(4)], T=T)
    ref = reference_histograms([log])
    dev = realism_deviation(histograms(signals(log, log.role == ROLE_BACKGROUND)), ref)
    assert set(dev) == {"acc_lon", "acc_lat", "jerk", "speed", "mean", "mean_with_speed"}
    assert all(v == pytest.approx(0.0, abs=1e-12) for v in dev.values())


def test_harsh_braking_against_smooth_reference_is_clearly_larger():
    T = 200
    ref = reference_histograms([_agents_log(*[_smooth(T, s) for s in range(6)], T=T)])
    smooth = adversary_realism(_agents_log(dict(_smooth(T, 11), **ADV), T=T), ref)
    harsh = adversary_realism(_agents_log(dict(_braking(T, 6.0), **ADV), T=T), ref)
    assert harsh["acc_lon"] > 0.2 and harsh["jerk"] > 2 * smooth["jerk"]
    assert harsh["mean"] > 3 * smooth["mean"] and harsh["mean"] > 0.1
    assert np.isfinite(harsh["mean_with_speed"])


def test_values_outside_the_ranges_are_clipped_into_the_end_bins():
    h = histograms({"acc_lon": np.array([-6.0, -2.5, 0.1, 9.0]), "acc_lat": np.zeros(3), "jerk": np.array([5.0]),
                    "speed": np.array([55.0, 1.0])})
    assert h["acc_lon"].sum() == pytest.approx(1.0)
    assert h["acc_lon"][0] == pytest.approx(0.5) and h["acc_lon"][-1] == pytest.approx(0.25)
    assert h["jerk"][-1] == 1.0 and h["speed"][-1] == 0.5
    assert all(len(v) == BINS for v in h.values())


def test_slow_starters_are_excluded():
    T = 100
    slow = track(T, 0, 0, speed=0.2, accel=np.full(T, 1.0))
    fast = track(T, 0, 4.0, speed=8.0)
    log = _agents_log(slow, fast, T=T)
    assert all(len(v) == 0 for v in signals(log, np.array([1])).values())
    both = signals(log, np.array([1, 2]))
    only_fast = signals(log, np.array([2]))
    assert all(np.array_equal(both[k], only_fast[k]) for k in both)
    # no samples: the distances are undefined (NaN), not 0
    dev = realism_deviation(histograms(signals(log, np.array([1]))), histograms(only_fast))
    assert np.isnan(dev["mean"])


def test_deviation_grows_monotonically_with_the_perturbation():
    T = 300
    t = np.arange(T) * DT
    ref = reference_histograms([_agents_log(*[track(T, 0, 4.0 * i, speed=12.0 + i) for i in range(3)], T=T)])
    devs = [adversary_realism(_agents_log(dict(track(T, 0, 0, speed=15.0, accel=a * np.sin(2 * np.pi * t / 6.0)), **ADV),
                                          T=T), ref) for a in (0.0, 0.25, 0.5, 1.0, 1.5)]
    for key in ("acc_lon", "jerk", "mean"):
        vals = [d[key] for d in devs]
        assert all(b > a for a, b in zip(vals, vals[1:])), (key, vals)
    assert devs[0]["mean"] == pytest.approx(0.0, abs=1e-9)


def test_histogram_w1_matches_scipy_on_bin_centres():
    rng = np.random.default_rng(0)
    lo, hi = RANGES["jerk"]
    centres = lo + (np.arange(BINS) + 0.5) * (hi - lo) / BINS
    for _ in range(5):
        p, q = rng.random(BINS), rng.random(BINS)
        p, q = p / p.sum(), q / q.sum()
        assert wasserstein_hist(p, q, (hi - lo) / BINS) == pytest.approx(wasserstein_distance(centres, centres, p, q))


def test_reference_pools_background_agents_of_several_logs_and_bad_input_fails():
    T = 100
    a = _agents_log(track(T, 0, 0, speed=10.0), T=T)
    b = _agents_log(track(T, 0, 0, speed=30.0), dict(track(T, 0, 4, speed=5.0), **ADV), T=T)
    ref = reference_histograms([a, b])
    speed_bins = np.flatnonzero(ref["speed"])
    assert len(speed_bins) == 2 and ref["speed"].sum() == pytest.approx(1.0)  # 10 and 30 m/s, not the adversary's 5
    with pytest.raises(UserError, match="agent index"):
        signals(a, np.array([7]))
    with pytest.raises(UserError, match="missing"):
        realism_deviation({"acc_lon": ref["acc_lon"]}, ref)


def test_pooled_deviation_averages_histograms_across_scenes():
    T = 200
    ref = reference_histograms([_agents_log(*[_smooth(T, s) for s in range(6)], T=T)])
    brake = adversary_histograms(_agents_log(dict(_braking(T, 6.0), **ADV), T=T))
    calm = adversary_histograms(_agents_log(dict(_smooth(T, 11), **ADV), T=T))
    one = pooled_deviation([(brake, ref)])
    assert one == pytest.approx(realism_deviation(brake, ref))  # one scene: the per-scene deviation
    both = pooled_deviation([(brake, ref), (calm, ref)])
    per_scene = np.mean([realism_deviation(h, ref)["mean"] for h in (brake, calm)])
    assert both["mean"] <= per_scene + 1e-12  # W1 is convex: pooling never exceeds the mean over scenes
    assert both["mean"] > realism_deviation(calm, ref)["mean"]  # the braking scene still shows
    lists = {k: list(v) for k, v in brake.items()}  # as stored in the records (JSON lists)
    assert pooled_deviation([(lists, {k: list(v) for k, v in ref.items()})])["mean"] == pytest.approx(one["mean"])
    empty = {k: np.full(BINS, np.nan) for k in RANGES}  # a scene without samples is left out
    assert pooled_deviation([(brake, ref), (empty, ref)])["mean"] == pytest.approx(one["mean"])
    assert np.isnan(pooled_deviation([(empty, ref)])["mean"])


def test_local_reference_keeps_the_traffic_near_the_ego():
    """A bend near the ego, straight road far away: the local reference is the traffic on the bend."""
    T = 100
    v, R = 20.0, 400.0
    th = v / R * np.arange(T) * DT
    bend = lambda y0: {"x": R * np.sin(th), "y": y0 + R * (1 - np.cos(th)), "heading": th, "speed": np.full(T, v)}  # noqa: E731
    log = make_log(bend(0.0), bend(4.0), bend(-4.0), track(T, 0.0, 300.0, speed=v), track(T, 0.0, 304.0, speed=v),
                   dict(bend(8.0), **ADV))
    assert near_ego(log, 100.0).tolist() == [False, True, True, False, False, False]  # background only
    local, everyone = reference_histograms([log], radius=100.0), reference_histograms([log])
    on_bend = histograms(signals(log, np.array([5])))
    assert realism_deviation(on_bend, local)["acc_lat"] == pytest.approx(0.0, abs=1e-9)
    assert realism_deviation(on_bend, everyone)["acc_lat"] > 0.3 * v * v / R  # half the reference drives straight


# ---------------------------------------------------------------- controlled window, leave-one-out, floor
def test_realism_counts_only_the_frames_the_model_drove():
    """A hard brake while SUMO drove it (before the takeover, after the release) is not the model's."""
    T = 200
    ref = reference_histograms([_agents_log(*[_smooth(T, s) for s in range(6)], T=T)])
    calm = dict(_smooth(T, 11), **ADV)
    braked = dict(calm, **{k: v for k, v in _braking(T, 6.0, t0=1.0, t1=3.0).items() if k in ("x", "speed")})
    braked["x"] = np.where(np.arange(T) * DT < 4.0, braked["x"], calm["x"] - calm["x"][40] + braked["x"][40])
    whole = adversary_realism(_agents_log(braked, T=T, takeover=0.0), ref)
    model_part = adversary_realism(_agents_log(braked, T=T, takeover=5.0), ref)
    smooth = adversary_realism(_agents_log(calm, T=T, takeover=5.0), ref)
    assert whole["acc_lon"] > 0.2 and model_part["acc_lon"] == pytest.approx(smooth["acc_lon"], abs=1e-9)
    log = _agents_log(dict(_braking(T, 6.0, t0=15.0, t1=18.0), **ADV), T=T, takeover=0.0, release=12.0)
    assert controlled_window(log) == (0, 120)
    steady = _agents_log(dict(_braking(T, 0.0, t0=15.0, t1=18.0), **ADV), T=T, takeover=0.0, release=12.0)
    assert adversary_realism(log, ref) == pytest.approx(adversary_realism(steady, ref))  # braked after the release
    assert np.isnan(adversary_realism(make_log(track(T, 0.0, -500.0, speed=10.0), calm), ref)["mean"])  # never taken


def test_a_vehicle_is_not_in_the_reference_it_is_scored_against():
    T = 200
    log = _agents_log(*[_smooth(T, s) for s in range(3)], dict(_braking(T, 6.0), id="harsh"), T=T)
    with_it = reference_histograms([log])
    without = reference_histograms([log], exclude=["harsh"])
    harsh = realism_histograms(realism_signals(log, log.agent_ids == "harsh"))
    assert realism_deviation(harsh, without)["acc_lon"] > realism_deviation(harsh, with_it)["acc_lon"]
    alone = reference_histograms([_agents_log(*[_smooth(T, s) for s in range(3)], T=T)])
    assert all(without[k] == pytest.approx(alone[k]) for k in alone)


def test_noise_floor_is_leave_one_out_over_windows_of_the_same_length():
    T = 200
    same = _agents_log(*[dict(track(T, 0.0, 4.0 * i, speed=15.0), id=f"v{i}") for i in range(5)], T=T)
    floor = realism_floor(same, 100)
    assert floor["vehicles"] == 5 and floor["mean"] == pytest.approx(0.0, abs=1e-9)  # identical drivers
    mixed = _agents_log(*[_smooth(T, s) for s in range(5)], T=T)
    short, long = realism_floor(mixed, 30), realism_floor(mixed, 200)
    assert short["vehicles"] == long["vehicles"] == 5
    assert short["mean"] > 0 and long["mean"] > 0
    assert realism_floor(mixed, 201)["vehicles"] == 0 and np.isnan(realism_floor(mixed, 201)["mean"])
    # leave-one-out by hand for one vehicle: its first 30 frames against the other four whole tracks
    ids = [str(i) for i in mixed.agent_ids[1:]]
    own = realism_histograms(realism_signals(mixed, [1], (0, 30)))
    rest = reference_histograms([mixed], exclude=[ids[0]])
    by_hand = [realism_deviation(realism_histograms(realism_signals(mixed, [i + 1], (0, 30))),
                                 reference_histograms([mixed], exclude=[ids[i]]))["mean"] for i in range(5)]
    assert realism_deviation(own, rest)["mean"] == pytest.approx(by_hand[0])
    assert short["mean"] == pytest.approx(np.mean(by_hand))
