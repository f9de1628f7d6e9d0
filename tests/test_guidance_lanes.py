"""Lane-change guidance on a curved SUMO road; the [guidance] TOML table and its errors."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from networks.errors import UserError
from networks.lanemap import LaneMap
from networks.presets import resolve_network
from planners.diffusion.normalise import traj_to_model
from planners.guidance.config import load_guidance, parse_guidance
from planners.guidance.dps import guidance_step
from planners.guidance.dapse import PRESETS
from planners.guidance.energies import DrivableArea, LaneChange
from planners.guidance.energies.base import GuidanceScene
from planners.guidance.geometry import scene_from_lanemap
from sumo_bridge.frames import points_into

torch.set_num_threads(1)


def _curved_setup():
    lm = LaneMap.from_net(resolve_network("highway-curved"))
    # the most curved multi-lane edge
    best = None
    for e in lm.edge_ids:
        lanes = lm.lanes_of(e)
        if len(lanes) < 2 or e.startswith(":"):
            continue
        c = lm.centerline(lanes[0])
        h = np.unwrap(np.arctan2(np.diff(c[:, 1]), np.diff(c[:, 0])))
        if best is None or np.ptp(h) > best[0]:
            best = (np.ptp(h), lanes)
    ego_lane, adj = int(best[1][0]), int(best[1][1])
    s0 = 0.3 * lm.length[ego_lane]
    (exy, eh) = lm.to_xy(np.array([ego_lane]), np.array([s0]), np.zeros(1))
    origin = np.array([exy[0, 0], exy[0, 1], eh[0]])
    return lm, ego_lane, adj, s0, origin


def test_lane_change_moves_adjacent_sample_into_ego_lane_on_a_curve():
    lm, ego_lane, adj, s0, origin = _curved_setup()
    smap = scene_from_lanemap(lm, origin)
    # an adversary driving along the adjacent lane, 10 m ahead, 20 m/s, 8 s
    s = s0 + 10.0 + 20.0 * 0.1 * np.arange(0, 81)
    wxy, wh = lm.to_xy(np.full(81, adj), s, np.zeros(81))
    exy = points_into(wxy, origin)
    rel = wh - origin[2]
    A = 2
    traj = torch.zeros(1, A, 80, 4)
    traj[0, 0, :, 0] = torch.linspace(2, 160, 80)
    traj[0, 0, :, 2] = 1.0
    traj[0, 1, :, :2] = torch.as_tensor(exy[1:], dtype=torch.float32)
    traj[0, 1, :, 2], traj[0, 1, :, 3] = torch.as_tensor(np.cos(rel[1:])), torch.as_tensor(np.sin(rel[1:]))
    cur = torch.zeros(A, 4)
    cur[0, 2] = 1.0
    cur[1] = torch.tensor([exy[0, 0], exy[0, 1], np.cos(rel[0]), np.sin(rel[0])], dtype=torch.float32)
    scene = GuidanceScene(cur, torch.tensor([[20.0, 0.0], [20.0, 0.0]]), torch.ones(A, dtype=torch.bool),
                  torch.full((A,), 4.5), torch.full((A,), 1.8), smap)
    e = LaneChange(1, trigger_distance=30.0)
    e.update(scene)
    assert e.active
    before = float(e(traj, scene))
    assert before > 2.5 ** 2  # one lane over
    x0 = traj_to_model(traj)
    for _ in range(16):  # the DPS guided steps of one low-noise sampling pass
        x0 = guidance_step(x0, e, scene, e.rows, lr=0.3)
    from planners.diffusion.normalise import traj_from_model
    out = traj_from_model(x0)
    assert float(e(out, scene)) < 0.05 * before
    # checked independently against SUMO's lane geometry in the world frame: LaneMap's Frenet offset
    c, s_ = np.cos(origin[2]), np.sin(origin[2])
    p = out[0, 1, :, :2].double().numpy()
    world = np.stack([origin[0] + c * p[:, 0] - s_ * p[:, 1], origin[1] + s_ * p[:, 0] + c * p[:, 1]], -1)
    _, d = lm.frenet(world[:60], np.full(60, ego_lane))  # the first 6 s stay on the ego lane's edge
    assert np.nanmax(np.abs(d[20:])) < 0.5
    # the drivable-area energy agrees with LaneMap's signed distance on this network
    sd_lm = lm.signed_distance_to_road(world[:40])
    sd_g = smap.signed_distance(out[0, 1, :40, :2].double()).numpy()
    assert np.allclose(sd_g, sd_lm, atol=0.3)
    assert float(DrivableArea(rows=(1,))(out, scene)) < 0.01  # mean penetration in metres


def test_guidance_toml(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text('[guidance]\nsampler = "dps"\n[guidance.dps]\nlr = 0.2\n[[guidance.energy]]\ntype = "lane_change"\n'
                 'agent = 1\ntrigger_distance = 25.0\n[[guidance.energy]]\ntype = "drivable_area"\nrows = [1]\n'
                 'weight = 0.5\n')
    spec = load_guidance(f)
    assert spec.sampler == "dps" and spec.dps.lr == 0.2 and spec.energy.rows == (1,)
    assert spec.energy.terms[1][0] == 0.5
    dap = parse_guidance({"guidance": {"sampler": "dapse", "dapse": {"preset": "fast", "J": 3},
                                       "energy": [{"type": "target_speed", "v_low": 1.0, "v_high": 2.0}]}})
    assert dap.dapse.J == 3 and dap.dapse.levels == PRESETS["fast"]["levels"]
    one = parse_guidance({"guidance": {"sampler": "dps", "dps": {"preset": "single", "lr": 0.4},
                                       "energy": [{"type": "lane_change", "agent": 1}]}})
    assert one.dps.lr == 0.4 and one.dps.inner == 2 and one.dps.smooth_s == 0.3  # preset, then the keys
    assert spec.dps.inner == 1  # no preset: "replan", the closed-loop default


@pytest.mark.parametrize("doc, msg", [
    ({"guidance": {"sampler": "magic"}}, "unknown sampler"),
    ({"guidance": {"sampler": "dps", "energy": [{"type": "teleport"}]}}, "unknown energy type"),
    ({"guidance": {"sampler": "dps", "energy": [{"type": "ttc", "agent": 1, "speed": 3}]}}, "no parameter"),
    ({"guidance": {"sampler": "dps", "energy": [{"type": "ttc"}]}}, "needs agent"),
    ({"guidance": {"sampler": "dps", "energy": [{"type": "ttc", "agent": "x"}]}}, "wrong type"),
    ({"guidance": {"sampler": "dps"}}, "at least one"),
    ({"guidance": {"sampler": "dapse", "dapse": {"preset": "warp"}, "energy": [{"type": "collision"}]}}, "preset"),
    ({"guidance": {"sampler": "dapse", "dapse": {"jumps": 1}, "energy": [{"type": "collision"}]}}, "unknown key"),
    ({"nothing": 1}, "no [guidance] table"),
    ({"guidance": {"sampler": "dps", "dps": {"preset": "huge"}, "energy": [{"type": "collision"}]}}, "dps preset"),
    ({"guidance": {"sampler": "dps", "dps": 0.5, "energy": [{"type": "collision"}]}}, "must be a table"),
])
def test_guidance_config_errors(doc, msg):
    with pytest.raises(UserError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        parse_guidance(doc)


def test_malformed_toml_and_cli_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[guidance\nsampler=")
    with pytest.raises(UserError, match="not valid TOML"):
        load_guidance(bad)
    from sumo_bridge_cli.main import main
    rc = main(["guidance-eval", "--data", str(tmp_path), "--weights", str(tmp_path / "none.pt"), "-o",
               str(tmp_path / "o"), "--quiet"])
    assert rc == 2 and "do not exist" in capsys.readouterr().err


@pytest.mark.slow
def test_dps_steps_bring_an_off_road_sample_back_on_a_curve():
    lm, ego_lane, adj, s0, origin = _curved_setup()
    smap = scene_from_lanemap(lm, origin)
    s = s0 + 20.0 * 0.1 * np.arange(0, 81)
    rightmost = int(lm.lanes_of(lm.edge_ids[lm.edge_of[ego_lane]])[0])
    wxy, wh = lm.to_xy(np.full(81, rightmost), s, np.full(81, -3.0))  # 3 m right of the rightmost lane: off-road
    exy = points_into(wxy, origin)
    traj = torch.zeros(1, 1, 80, 4)
    traj[0, 0, :, :2] = torch.as_tensor(exy[1:], dtype=torch.float32)
    traj[0, 0, :, 2] = 1.0
    cur = torch.tensor([[exy[0, 0], exy[0, 1], 1.0, 0.0]], dtype=torch.float32)
    scene = GuidanceScene(cur, torch.tensor([[20.0, 0.0]]), torch.ones(1, dtype=torch.bool), torch.tensor([5.176]),
                  torch.tensor([2.297]), smap)
    e = DrivableArea(rows=(0,))
    before = float(e(traj, scene))
    x0 = traj_to_model(traj)
    for _ in range(16):
        x0 = guidance_step(x0, e, scene, (0,), lr=0.3)
    from planners.diffusion.normalise import traj_from_model
    after = float(e(traj_from_model(x0), scene))
    assert before > 1.0 and after < 0.1 * before


def test_road_edges_are_built_only_when_an_energy_reads_them():
    """The scene map clips the network's drivable area on first use (only the drivable-area energy reads it),
    to the same polylines as building it at once; a scene converted to another dtype stays lazy too."""
    from planners.guidance.geometry import road_edges

    lm, _, _, _, origin = _curved_setup()
    smap = scene_from_lanemap(lm, origin)
    assert callable(smap.edges_source)
    sc = GuidanceScene(torch.zeros(1, 4), torch.zeros(1, 2), torch.ones(1, dtype=torch.bool), torch.full((1,), 4.5),
               torch.full((1,), 1.8), smap).to(torch.float64)
    assert callable(sc.map.edges_source) and callable(smap.edges_source)
    ref = road_edges(lm.drivable_area, 260.0, 2.0, origin=origin)
    assert torch.equal(smap.edges.points, ref.points) and not callable(smap.edges_source)
    assert sc.map.edges.points.dtype == torch.float64
    torch.testing.assert_close(sc.map.edges.points, ref.points.double())
