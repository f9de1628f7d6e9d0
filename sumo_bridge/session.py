"""One SUMO simulation, driven through libsumo (headless) or TraCI (sumo-gui), with the same API.

libsumo runs one simulation per process and holds the GIL: parallelism means processes, and a
second session in a process must wait until the first is closed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from networks.errors import UserError
from networks.signals import SignalLinks
from networks.sumo_tools import find_tool

from .states import VehicleStates
from .traffic_models import check_lane_change_model
from .vehicle import front_to_center, sumo_angle_to_yaw

GHOST_PREFIX = "ghost."



class SumoError(Exception):
    """SUMO itself failed (the batch files such a failure under "sumo", whatever the message says)."""


class SumoStartError(SumoError, UserError):
    """SUMO refused to start on the given network or route files: bad input, one line."""

@dataclass
class SessionConfig:
    net_path: Path
    route_files: list[Path] = field(default_factory=list)
    additional_files: list[Path] = field(default_factory=list)  # vTypes, routes, signal programs, rerouters, ...
    begin: float = 0.0  # s: SUMO's clock at the start (a configuration's <time><begin>)
    seed: int = 0
    step_length: float = 0.1
    lane_change: str = "lc2013"  # "lc2013" (lane-change duration) or "sl2015" (sublane model)
    lane_change_duration: float = 3.0
    lateral_resolution: float = 0.8
    fcd_path: Path | None = None
    gui: bool = False
    traci: bool = False  # TraCI over a socket instead of libsumo (implied by gui)
    extra_args: list[str] = field(default_factory=list)

    def command_line(self) -> list[str]:
        binary = find_tool("sumo-gui" if self.gui else "sumo")
        args = [binary, "-n", str(self.net_path), "--step-length", str(self.step_length), "--seed", str(self.seed),
                "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
                # collisions of remote-controlled vehicles are only seen with these
                # (SUMO documentation: Simulation/Safety)
                "--collision.action", "warn", "--collision.mingap-factor", "0",
                "--collision.check-junctions", "true", "--time-to-teleport", "-1",
                "--default.speeddev", "0.1"]
        if self.route_files:
            args += ["-r", ",".join(str(p) for p in self.route_files)]
        if self.additional_files:
            args += ["-a", ",".join(str(p) for p in self.additional_files)]
        if self.begin:
            args += ["-b", f"{self.begin:g}"]
        if check_lane_change_model(self.lane_change) == "sl2015":
            args += ["--lateral-resolution", str(self.lateral_resolution)]
        else:
            args += ["--lanechange.duration", str(self.lane_change_duration)]
        if self.fcd_path is not None:
            args += ["--fcd-output", str(self.fcd_path), "--fcd-output.acceleration", "true"]
        if self.gui:
            args += ["--start", "true", "--quit-on-end", "true"]
        return args + list(self.extra_args)


class SumoSession:
    """Start, step, read and close one simulation. Use as a context manager."""

    def __init__(self, config: SessionConfig):
        self.config = config
        if config.gui or config.traci:
            import traci as api
        else:
            import libsumo as api
        self.api = api
        self._sizes: dict[str, tuple[float, float]] = {}
        self.running = False

    def __enter__(self) -> "SumoSession":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        try:
            self.api.start(self.config.command_line())
        except Exception as err:  # SUMO reports bad networks/routes here
            raise SumoStartError(f"SUMO could not start on {self.config.net_path}: "
                                 f"{str(err).strip().splitlines()[-1]}") from None
        self.running = True

    def close(self) -> None:
        if self.running:
            self.api.close()
            self.running = False

    @property
    def time(self) -> float:
        return float(self.api.simulation.getTime())

    def step(self) -> None:
        self.api.simulationStep()

    def read_states(self) -> VehicleStates:
        """Every (non-ghost) vehicle's box-centre state: four libsumo getters per vehicle, sizes read once.

        Measured against subscriptions (179 vehicles): getAllSubscriptionResults alone costs ~2x these
        getters (it builds a dict per vehicle), per-vehicle getSubscriptionResults saves ~10 %."""
        v = self.api.vehicle
        ids = [i for i in v.getIDList() if not i.startswith(GHOST_PREFIX)]
        n = len(ids)
        fx, fy, ang, spd, acc, ln, wd = (np.empty(n) for _ in range(7))
        for k, vid in enumerate(ids):
            fx[k], fy[k] = v.getPosition(vid)
            ang[k] = v.getAngle(vid)
            spd[k] = v.getSpeed(vid)
            acc[k] = v.getAcceleration(vid)
            size = self._sizes.get(vid)
            if size is None:
                size = self._sizes[vid] = (v.getLength(vid), v.getWidth(vid))
            ln[k], wd[k] = size
        heading = sumo_angle_to_yaw(ang)
        cx, cy = front_to_center(fx, fy, heading, ln)
        return VehicleStates(ids, cx, cy, heading, spd, acc, ln, wd)

    def read_signals(self, links: SignalLinks) -> np.ndarray:
        """[K] state codes of the network's signalised links (networks.signals), one getter per light."""
        if not len(links):
            return np.zeros(0, dtype=np.int8)
        tl = self.api.trafficlight
        return links.codes({tls: tl.getRedYellowGreenState(tls) for tls in links.lights})
