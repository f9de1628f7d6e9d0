"""Record SUMO-driven traffic at 10 Hz: every vehicle's state every step, and each vehicle's route."""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from networks.highway import HighwayParams
from networks.urban import UrbanGridParams
from networks.lanemap import LaneMap
from networks.presets import resolve_network
from networks.routes import main_route, route_lanes, side_flows
from sumo_bridge.demand import free_speed, route_demand, write_route_file
from sumo_bridge.history import AgentHistory
from sumo_bridge.session import SessionConfig, SumoSession

from .recipe import SimSpec


@dataclass
class Recording:
    net_path: Path
    lanemap: LaneMap
    history: AgentHistory
    routes: dict[str, np.ndarray]  # vehicle id -> lane indices of its route


def network_of(spec: SimSpec) -> Path:
    if "preset" in spec.network:
        return resolve_network(spec.network["preset"])
    if "urban" in spec.network:
        return UrbanGridParams(**spec.network["urban"]).build()
    return HighwayParams(**spec.network).build()


def record(spec: SimSpec, warmup_s: float, record_s: float, dt: float = 0.1) -> Recording:
    net = network_of(spec)
    lm = LaneMap.from_net(net)
    rng = np.random.default_rng(spec.seed)
    main = main_route(lm)
    side = side_flows(lm, main, spec.density * free_speed(lm, main) * 3.6 * 0.5, rng)
    demand = route_demand(lm, main, spec.density, side)
    history = AgentHistory(dt, num_signals=len(lm.signals))
    routes: dict[str, np.ndarray] = {}
    by_route: dict[tuple[str, ...], np.ndarray] = {}
    with tempfile.TemporaryDirectory() as tmp:
        rf = write_route_file(Path(tmp) / "r.rou.xml", demand, spec.traffic_model, spec.seed,
                              model_overrides=spec.overrides)
        cfg = SessionConfig(net_path=net, route_files=[rf], seed=spec.seed, lane_change=spec.lane_change,
                            step_length=dt)
        with SumoSession(cfg) as ses:
            for _ in range(int(round(warmup_s / dt))):
                ses.step()
            for _ in range(int(round(record_s / dt))):
                ses.step()
                st = ses.read_states()
                history.append(ses.time, st, ses.read_signals(lm.signals))
                for vid in st.ids:
                    if vid not in routes:
                        edges = tuple(ses.api.vehicle.getRoute(vid))
                        if edges not in by_route:
                            by_route[edges] = route_lanes(lm, list(edges))
                        routes[vid] = by_route[edges]
    return Recording(net, lm, history, routes)
