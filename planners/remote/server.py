"""A remote planner server in Python: any planner spec the registry loads, served over the wire format.

One thread per connection, one planner instance per connection (a run's state never leaks into another's);
idle instances are kept for the next connection, so a planner is built once per concurrent run, not per run.
Networks arrive once per content digest and are kept in the server's cache directory.
"""
from __future__ import annotations

import socket
import socketserver
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from networks.digests import content_sha256
from networks.lanemap import LaneMap
from sumo_bridge.planner import PlannerContext

from . import protocol as wire


class PlannerService:
    """What every connection shares: the planner spec, the idle planners, the networks by digest."""

    def __init__(self, spec: str, cache_dir: Path | None = None, guidance: str | None = None):
        from planners.registry import load_planner, parse_planner

        self.ref, self.guidance = parse_planner(spec), guidance
        self._load = load_planner
        self.cache_dir = Path(cache_dir) if cache_dir else Path(tempfile.mkdtemp(prefix="sumo-bridge-planner-"))
        self._lock = threading.Lock()
        self._idle = [self.new_planner()]  # built now: a planner that cannot be built fails at start-up
        self._nets: dict[str, tuple[Path, LaneMap]] = {}

    def new_planner(self):
        return self._load(self.ref, self.guidance)

    def take(self):
        with self._lock:
            if self._idle:
                return self._idle.pop()
        return self.new_planner()

    def give_back(self, planner) -> None:
        with self._lock:
            self._idle.append(planner)

    def network(self, sha256: str) -> tuple[Path, LaneMap] | None:
        with self._lock:
            if sha256 in self._nets:
                return self._nets[sha256]
        for path in (self.cache_dir / sha256).glob("*"):
            if content_sha256(path) == sha256:
                return self._remember(sha256, path)
        return None

    def store_network(self, sha256: str, name: str, content: bytes) -> tuple[Path, LaneMap]:
        import hashlib

        if hashlib.sha256(content).hexdigest() != sha256:
            raise ValueError("network content does not match its sha256")
        name = Path(name).name or "network.net.xml"
        folder = self.cache_dir / sha256
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / name
        tmp = folder / f".{name}.{threading.get_ident()}"
        tmp.write_bytes(content)
        tmp.replace(path)
        return self._remember(sha256, path)

    def _remember(self, sha256: str, path: Path) -> tuple[Path, LaneMap]:
        entry = (path, LaneMap.from_net(path))
        with self._lock:
            return self._nets.setdefault(sha256, entry)


def _context(raw: dict, net: tuple[Path, LaneMap]) -> PlannerContext:
    path, lm = net
    index = {lane: i for i, lane in enumerate(lm.lane_ids)}
    ids = [str(x) for x in raw.get("route_lane_ids", [])]
    missing = [x for x in ids if x not in index]
    if missing:
        raise ValueError(f"route lanes not in the network: {', '.join(missing[:3])}")
    return PlannerContext(net_path=path, lanemap=lm, route_edges=[str(e) for e in raw.get("route_edges", [])],
                          route_lanes=np.array([index[x] for x in ids], dtype=int), dt=float(raw["dt"]),
                          vehicle=wire.vehicle_params(raw.get("vehicle", {})), seed=int(raw["seed"]),
                          role=str(raw.get("role", "ego")))


class _Connection(socketserver.BaseRequestHandler):
    server: "PlannerServer"

    def handle(self) -> None:
        sock: socket.socket = self.request
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        service, planner = self.server.service, None
        try:
            message = wire.receive(sock)
            try:
                wire.check_hello(message)
            except (wire.ProtocolError, wire.RemoteError) as err:
                wire.send(sock, {"type": "error", "message": str(err)})
                return
            wire.send(sock, wire.hello(service.ref.spec))
            context_raw = None
            while True:
                message = wire.receive(sock)
                kind = message["type"]
                try:
                    if kind == "reset":
                        context_raw = message.get("context") or {}
                        sha = str((context_raw.get("network") or {}).get("sha256", ""))
                        net = service.network(sha)
                        if net is None:
                            wire.send(sock, {"type": "need_network", "sha256": sha})
                            continue
                        answer, planner = self._reset(service, planner, context_raw, net)
                    elif kind == "network":
                        if context_raw is None:
                            raise ValueError("a network message before any reset")
                        net = service.store_network(str(message.get("sha256")), str(message.get("name", "")),
                                                    bytes(message.get("content", b"")))
                        answer, planner = self._reset(service, planner, context_raw, net)
                    elif kind == "plan":
                        if planner is None:
                            raise ValueError("a plan message before a reset")
                        traj = planner.plan(wire.observation_from(message))
                        answer = wire.trajectory_message(traj, getattr(planner, "neighbor_predictions", None))
                    else:
                        raise ValueError(f"unknown message type {kind!r}")
                except wire.ProtocolError:
                    raise
                except Exception as err:  # noqa: BLE001 - the planner's failure, told to the bridge
                    answer = {"type": "error", "message": f"{type(err).__name__}: {err}"}
                wire.send(sock, answer)
        except (ConnectionError, OSError):
            pass  # the bridge closed the run's connection
        except wire.ProtocolError as err:
            try:
                wire.send(sock, {"type": "error", "message": str(err)})
            except OSError:
                pass
        finally:
            if planner is not None:
                service.give_back(planner)

    @staticmethod
    def _reset(service: PlannerService, planner, context_raw: dict, net) -> tuple[dict, object]:
        planner = planner if planner is not None else service.take()
        planner.reset(_context(context_raw, net))
        config = getattr(planner, "observation_config", None)
        return {"type": "ready", "observation_config": None if config is None else config.to_dict()}, planner


class PlannerServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, service: PlannerService, host: str = "127.0.0.1", port: int = 0):
        self.service = service
        super().__init__((host, port), _Connection)

    @property
    def port(self) -> int:
        return self.server_address[1]


def serve(spec: str, host: str = "127.0.0.1", port: int = 0, cache_dir: Path | None = None,
          guidance: str | None = None) -> None:
    """Serve `spec` until interrupted; prints `listening on HOST:PORT` once it accepts connections."""
    server = PlannerServer(PlannerService(spec, cache_dir, guidance), host, port)
    print(f"listening on {host}:{server.port}", flush=True)
    sys.stdout.flush()
    try:
        server.serve_forever(poll_interval=0.2)
    finally:
        server.server_close()
