"""SUMO's blind spot: a moveToXY vehicle straddling two lanes is seen on one only (SUMO 1.28: it gets no shadow lane).

A follower in the neighbour lane must brake for the straddling external vehicle thanks to its ghost,
and - the control case, which shows the test can fail - drives through it without the ghost.
"""
from __future__ import annotations

import numpy as np
import pytest

from networks.lanemap import LaneMap
from networks.presets import resolve_network
from networks.routes import main_route
from sumo_bridge.demand import BACKGROUND_TYPE, EGO_TYPE
from sumo_bridge.external import ExternalVehicle, Pose
from sumo_bridge.geometry import box_corners, boxes_overlap
from sumo_bridge.session import SessionConfig, SumoSession
from sumo_bridge.vehicle import VehicleParams

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them


def _routes(path, edges):
    path.write_text(f"""<routes>
  <vType id="{BACKGROUND_TYPE}" carFollowModel="IDM" accel="1.0" decel="3.0" emergencyDecel="9" tau="1.2"
         minGap="2.0" length="4.8" width="1.9" speedDev="0" sigma="0"/>
  <vType id="{EGO_TYPE}" carFollowModel="IDM" length="5.176" width="2.297" speedDev="0"/>
  <route id="main" edges="{' '.join(edges)}"/>
</routes>
""")
    return path


def _straddle_run(tmp_path, ghosts: bool) -> tuple[float, float, bool]:
    """(follower min speed, min bumper gap along the lane, boxes ever overlapped)."""
    net = resolve_network("highway-2lane")
    lm = LaneMap.from_net(net)
    edges = main_route(lm)
    params = VehicleParams()
    lane0, lane1 = lm.index[f"{edges[0]}_0"], lm.index[f"{edges[0]}_1"]
    s_ego = 200.0
    # centre 1.6 m left of lane 0's centre: the body reaches about 1 m into lane 1
    xy, heading = lm.to_xy(np.array([lane0]), np.array([s_ego]), np.array([1.6]))
    pose = Pose(float(xy[0, 0]), float(xy[0, 1]), float(heading[0]), 0.0)
    with SumoSession(SessionConfig(net, [_routes(tmp_path / f"r{ghosts}.rou.xml", edges)], seed=1)) as ses:
        v = ses.api.vehicle
        v.add("ego", "main", typeID=EGO_TYPE, depart="now", departLane="0", departPos=f"{s_ego:.1f}", departSpeed="0")
        ego = ExternalVehicle(ses.api, "ego", "main", EGO_TYPE, params, lm, ghosts=ghosts)
        ego.detach("ego")
        v.add("follower", "main", typeID=BACKGROUND_TYPE, depart="now", departLane="1", departPos="60",
              departSpeed="20")
        ses.step()
        v.setLaneChangeMode("follower", 0)
        ego.push(pose)
        ses.step()
        assert ego.ghost_active == ghosts
        min_speed, min_gap, overlapped = np.inf, np.inf, False
        for _ in range(250):
            ego.push(pose)
            ses.step()
            st = ses.read_states()
            if "follower" not in st.ids:
                break
            f, e = st.row("follower"), st.row("ego")
            corners = box_corners(st.x, st.y, st.heading, st.length, st.width)
            overlapped |= bool(boxes_overlap(corners[[f]], corners[[e]])[0, 0])
            s_f, _ = lm.frenet(np.array([[st.x[f], st.y[f]]]), np.array([lane1]))
            min_gap = min(min_gap, s_ego - params.length / 2 - (s_f[0] + st.length[f] / 2))
            min_speed = min(min_speed, st.speed[f])
    return float(min_speed), float(min_gap), overlapped


def test_follower_brakes_for_straddling_vehicle(tmp_path):
    min_speed, min_gap, overlapped = _straddle_run(tmp_path, ghosts=True)
    assert not overlapped
    assert min_speed < 0.5  # it stopped behind the intruding body
    assert min_gap > 0.0


def test_without_ghost_the_follower_drives_through(tmp_path):
    min_speed, _, overlapped = _straddle_run(tmp_path, ghosts=False)
    assert overlapped and min_speed > 5.0


@pytest.mark.parametrize("keep_speed", [None, 20.0])
def test_released_vehicle_drives_on_under_sumo(tmp_path, keep_speed):
    """An external vehicle handed back (the adversary once its test is over) gets SUMO's own modes back,
    loses its ghost and is driven by SUMO again along its lane: at the speed it is told to keep, or else
    accelerating towards its desired speed as its car-following model does."""
    net = resolve_network("highway-2lane")
    lm = LaneMap.from_net(net)
    edges = main_route(lm)
    params = VehicleParams()
    lane0 = lm.index[f"{edges[0]}_0"]
    xy, heading = lm.to_xy(np.array([lane0]), np.array([200.0]), np.array([1.6]))  # straddling: a ghost
    with SumoSession(SessionConfig(net, [_routes(tmp_path / "r.rou.xml", edges)], seed=1)) as ses:
        v = ses.api.vehicle
        v.add("adv", "main", typeID=BACKGROUND_TYPE, depart="now", departLane="0", departPos="200", departSpeed="20")
        ses.step()
        modes = v.getSpeedMode("adv"), v.getLaneChangeMode("adv")
        ext = ExternalVehicle(ses.api, "adv", "main", BACKGROUND_TYPE, params, lm)
        ext.detach("adv")
        assert (v.getSpeedMode("adv"), v.getLaneChangeMode("adv")) == (0, 0)
        for _ in range(3):
            ext.push(Pose(float(xy[0, 0]), float(xy[0, 1]), float(heading[0]), 20.0))
            ses.step()
        assert ext.ghost_active
        ext.release(keep_speed=keep_speed)
        assert (v.getSpeedMode("adv"), v.getLaneChangeMode("adv")) == modes
        assert not ext.ghost_active and ext.ghost_id not in v.getIDList()
        s0 = lm.frenet(np.array([v.getPosition("adv")]), np.array([lane0]))[0][0]
        for _ in range(20):
            ses.step()
        s1 = lm.frenet(np.array([v.getPosition("adv")]), np.array([lane0]))[0][0]
        assert 30.0 < s1 - s0 < 50.0  # ~2 s at ~20 m/s, by SUMO alone
        speed = v.getSpeed("adv")
        if keep_speed is None:
            assert speed > 21.0  # its model speeds up (accel 1 m/s^2 towards the lane's limit)
        else:
            assert speed == pytest.approx(keep_speed, abs=0.05)
