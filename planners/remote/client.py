"""The bridge's side of a remote planner: `--planner remote://HOST:PORT`.

A RemotePlanner is a Planner like any other: the run's PlannerGuard calls its reset() and plan() in the
planner's thread within their budget, so a slow server is a planner_timeout and an error answer a
planner_fault, each with the braking fallback. A connection that breaks (the server died, a malformed frame)
raises PlannerLost: one planner_fault, then the fallback for the rest of the run. Each run opens its own
connection in reset() and closes it when the run ends.
"""
from __future__ import annotations

import socket
from pathlib import Path

from networks.digests import content_sha256
from sumo_bridge.observation import Observation
from sumo_bridge.planner import PlannerContext, PlannerLost
from sumo_bridge.trajectory import Trajectory

from . import protocol as wire

SCHEME = "remote://"
CONNECT_TIMEOUT_S = 5.0  # to open a connection and read the server's hello; the calls after it: the guard's budget


def probe(host: str, port: int, timeout: float = CONNECT_TIMEOUT_S) -> dict:
    """Connect, exchange hellos, close: the server's hello, or OSError / ProtocolError / RemoteError."""
    with socket.create_connection((host, port), timeout=timeout) as sock:
        wire.send(sock, wire.hello())
        return wire.check_hello(wire.receive(sock))


class RemotePlanner:
    """A planner served by another process at `host:port` (docs/remote_planner.md)."""

    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        self.observation_config = None  # the server's sizes, from its ready answer
        self.neighbor_predictions = None
        self.server_planner: str | None = None  # what the server said it serves
        self._sock: socket.socket | None = None

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def reset(self, context: PlannerContext) -> None:
        self.close()
        try:
            sock = socket.create_connection((self.host, self.port), timeout=CONNECT_TIMEOUT_S)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock = sock
            wire.send(sock, wire.hello())
            self.server_planner = wire.check_hello(wire.receive(sock)).get("planner")
            sock.settimeout(None)  # from here on the guard's budget bounds every call
            net_sha = content_sha256(context.net_path)
            wire.send(sock, wire.context_message(context, net_sha))
            answer = wire.expect(wire.receive(sock), "ready", "need_network")
            if answer["type"] == "need_network":
                wire.send(sock, {"type": "network", "name": Path(context.net_path).name, "sha256": net_sha,
                                 "content": Path(context.net_path).read_bytes()})
                answer = wire.expect(wire.receive(sock), "ready")
            self.observation_config = wire.observation_config_from(answer.get("observation_config"))
        except (OSError, wire.ProtocolError, wire.RemoteError) as err:
            self.close()
            raise PlannerLost(self._why(err)) from None

    def plan(self, observation: Observation) -> Trajectory:
        sock = self._sock
        if sock is None:
            raise PlannerLost(f"remote planner {self.address}: not connected")
        try:
            wire.send(sock, wire.observation_message(observation))
            traj, self.neighbor_predictions = wire.trajectory_from(wire.receive(sock))
        except wire.RemoteError as err:  # the server's planner failed this plan; the next may succeed
            raise wire.RemoteError(f"remote planner {self.address}: {err}") from None
        except (OSError, wire.ProtocolError) as err:
            self.close()
            raise PlannerLost(self._why(err)) from None
        return traj

    def close(self) -> None:
        """End the run's connection (a call blocked on it in the planner's thread returns at once)."""
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()

    def _why(self, err: BaseException) -> str:
        return f"remote planner {self.address}: {type(err).__name__}: {err}"
