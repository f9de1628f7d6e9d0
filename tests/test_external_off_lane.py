"""A controlled vehicle SUMO has on no lane is taken out before SUMO steps on it (real SUMO)."""
from __future__ import annotations

import pytest

from networks.lanemap import LaneMap
from networks.presets import resolve_network
from networks.routes import main_route
from sumo_bridge.external import ExternalVehicle, Pose
from sumo_bridge.session import SessionConfig, SumoSession
from sumo_bridge.vehicle import VehicleParams

pytestmark = pytest.mark.slow


def test_a_vehicle_placed_off_every_lane_is_taken_out_and_the_run_steps_on():
    net = resolve_network("highway-3lane")
    lm = LaneMap.from_net(net)
    with SumoSession(SessionConfig(net_path=net)) as ses:
        ses.api.route.add("r", main_route(lm))
        ses.api.vehicle.add("x", "r", departPos="100")
        ses.step()
        ext = ExternalVehicle(ses.api, "x", "r", "DEFAULT_VEHTYPE", VehicleParams(), lm)
        ext.detach("x")
        x, y = ses.api.vehicle.getPosition("x")
        ext.push(Pose(x + 2.0, y, 0.0, 10.0))  # on the road
        ses.step()
        assert ses.api.vehicle.getLaneID("x") != "" and not ext.gone
        ext.push(Pose(x + 4.0, y + 40.0, 0.0, 10.0))  # 40 m beside the road: SUMO puts it on no lane
        ses.step()
        assert ses.api.vehicle.getLaneID("x") == ""
        ext.push(Pose(x + 6.0, y + 40.0, 0.0, 10.0))
        assert ext.gone == "SUMO placed it on no lane" and "x" not in ses.api.vehicle.getIDList()
        ext.push(Pose(x + 8.0, y, 0.0, 10.0))  # later pushes do nothing
        ses.step()
        assert "x" not in ses.api.vehicle.getIDList()
