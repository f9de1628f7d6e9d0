"""The remote planner wire format, version 1: length-prefixed MessagePack over one TCP connection per run.

A frame is a 4-byte big-endian unsigned length N followed by N bytes of one MessagePack map, whose "type"
names the message. Numeric arrays travel as array objects, {"dtype", "shape", "data"}: "data" is a bin of the
array's bytes, C order, little-endian. The messages, their sequence and versioning: docs/remote_planner.md;
the schema of every message: planners/remote/protocol.schema.json.
"""
from __future__ import annotations

import socket
import struct
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from sumo_bridge.observation import Observation, ObservationConfig
from sumo_bridge.trajectory import Trajectory
from sumo_bridge.vehicle import VehicleParams

PROTOCOL = "sumo-bridge-planner"
VERSION = 1
MAX_FRAME = 256 << 20  # bytes of one message: a network file is the largest
SCHEMA = Path(__file__).with_name("protocol.schema.json")

DTYPES = {"float64": "<f8", "float32": "<f4", "int64": "<i8", "int32": "<i4", "int8": "i1", "uint8": "u1",
          "bool": "?"}
_NAMES = {np.dtype(v): k for k, v in DTYPES.items()}
_HEADER = struct.Struct(">I")

# Observation fields sent as array objects, in the order of the schema
OBS_ARRAYS = ("neighbor_agents_past", "neighbor_mask", "lanes", "lanes_speed_limit", "lanes_has_speed_limit",
              "lane_mask", "route_lanes", "route_mask", "static_objects", "static_mask", "ego_state", "origin",
              "signals")


class ProtocolError(Exception):
    """A frame or message that breaks the wire format (the connection cannot be trusted after it)."""


# -- framing ---------------------------------------------------------------------------------------------------

def send(sock: socket.socket, message: dict) -> None:
    body = msgpack.packb(message, use_bin_type=True)
    if len(body) > MAX_FRAME:
        raise ProtocolError(f"a {message.get('type')} message of {len(body)} bytes is over the {MAX_FRAME}-byte "
                            "frame limit")
    sock.sendall(_HEADER.pack(len(body)) + body)


def _read_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray(n)
    view, got = memoryview(buf), 0
    while got < n:
        k = sock.recv_into(view[got:], n - got)
        if k == 0:
            raise ConnectionError("the connection closed" + (" mid-message" if got else ""))
        got += k
    return bytes(buf)


def receive(sock: socket.socket) -> dict:
    """The next message; ConnectionError at a clean end of the stream, ProtocolError on a malformed frame."""
    (n,) = _HEADER.unpack(_read_exact(sock, _HEADER.size))
    if n > MAX_FRAME:
        raise ProtocolError(f"a frame of {n} bytes is over the {MAX_FRAME}-byte limit")
    try:
        message = msgpack.unpackb(_read_exact(sock, n), raw=False, strict_map_key=False)
    except (ValueError, msgpack.UnpackException) as err:
        raise ProtocolError(f"a frame that is not MessagePack: {err}") from None
    if not isinstance(message, dict) or not isinstance(message.get("type"), str):
        raise ProtocolError("a message that is not a map with a string 'type'")
    return message


def expect(message: dict, *types: str) -> dict:
    """`message` when its type is one of `types`; an error message's text as RemoteError; else ProtocolError."""
    kind = message["type"]
    if kind == "error":
        raise RemoteError(str(message.get("message", "(no message)")))
    if kind not in types:
        raise ProtocolError(f"expected a {' or '.join(types)} message, got {kind!r}")
    return message


class RemoteError(Exception):
    """The server answered with an error message (the connection stays usable)."""


# -- arrays ----------------------------------------------------------------------------------------------------

def pack_array(a: np.ndarray) -> dict:
    a = np.asarray(a)
    dtype = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
    name = _NAMES.get(np.dtype(dtype))
    if name is None:
        a, name = a.astype("<f8"), "float64"
    return {"dtype": name, "shape": list(a.shape), "data": np.ascontiguousarray(a, DTYPES[name]).tobytes()}


def unpack_array(obj: Any, what: str) -> np.ndarray:
    """An array object, or (for hand-written servers) a plain MessagePack array of numbers."""
    if isinstance(obj, (list, tuple)):
        try:
            return np.asarray(obj, dtype=float)
        except (TypeError, ValueError):
            raise ProtocolError(f"{what}: a list that is not numbers") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"{what}: not an array object")
    dtype, shape, data = obj.get("dtype"), obj.get("shape"), obj.get("data")
    if dtype not in DTYPES:
        raise ProtocolError(f"{what}: dtype {dtype!r} is not one of {', '.join(DTYPES)}")
    if not (isinstance(shape, list) and all(isinstance(s, int) and s >= 0 for s in shape)) \
            or not isinstance(data, (bytes, bytearray)):
        raise ProtocolError(f"{what}: needs a shape (list of sizes) and data (bin)")
    size = np.dtype(DTYPES[dtype]).itemsize * int(np.prod(shape, dtype=np.int64))
    if len(data) != size:
        raise ProtocolError(f"{what}: {len(data)} data bytes for shape {shape} of {dtype} ({size} expected)")
    return np.frombuffer(data, DTYPES[dtype]).reshape(shape).copy()


# -- messages --------------------------------------------------------------------------------------------------

def hello(planner: str | None = None) -> dict:
    message = {"type": "hello", "protocol": PROTOCOL, "version": VERSION}
    if planner is not None:
        message["planner"] = planner
    return message


def check_hello(message: dict) -> dict:
    """A peer's hello of this protocol and version, else ProtocolError (RemoteError for an error answer)."""
    expect(message, "hello")
    if message.get("protocol") != PROTOCOL:
        raise ProtocolError(f"not a {PROTOCOL} peer (protocol {message.get('protocol')!r})")
    if message.get("version") != VERSION:
        raise ProtocolError(f"protocol version {message.get('version')!r}; this bridge speaks version {VERSION}")
    return message


def context_message(context, net_sha256: str) -> dict:
    """The reset message of a PlannerContext (its network by digest; the content follows if asked for)."""
    lm = context.lanemap
    lanes = np.asarray(context.route_lanes, dtype=np.int64)
    return {"type": "reset", "context": {
        "network": {"name": Path(context.net_path).name, "sha256": net_sha256,
                    "size": Path(context.net_path).stat().st_size},
        "route_edges": [str(e) for e in context.route_edges],
        "route_lane_ids": [str(lm.lane_ids[i]) for i in lanes],
        "route_lanes": pack_array(lanes),
        "dt": float(context.dt), "seed": int(context.seed), "role": str(context.role),
        "vehicle": {k: float(v) for k, v in asdict(context.vehicle).items()},
    }}


def vehicle_params(raw: Any) -> VehicleParams:
    if not isinstance(raw, dict):
        raise ProtocolError("context.vehicle: not a map")
    names = {f.name for f in fields(VehicleParams)}
    return VehicleParams(**{k: float(v) for k, v in raw.items() if k in names})


def observation_message(obs: Observation) -> dict:
    body = {name: pack_array(getattr(obs, name)) for name in OBS_ARRAYS}
    body.update(neighbor_ids=[str(i) for i in obs.neighbor_ids], time=float(obs.time), config=obs.config.to_dict())
    return {"type": "plan", "observation": body}


def observation_from(message: dict) -> Observation:
    body = message.get("observation")
    if not isinstance(body, dict):
        raise ProtocolError("plan: no observation map")
    arrays = {name: unpack_array(body.get(name), f"observation.{name}") for name in OBS_ARRAYS}
    config = body.get("config") or {}
    try:
        config = ObservationConfig(**config)
    except (TypeError, ValueError) as err:
        raise ProtocolError(f"observation.config: {err}") from None
    return Observation(**arrays, neighbor_ids=[str(i) for i in body.get("neighbor_ids", [])],
                       time=float(body.get("time", 0.0)), config=config)


def trajectory_message(traj: Trajectory, neighbor_predictions: np.ndarray | None = None) -> dict:
    body = {"frame": traj.frame, "t": pack_array(np.asarray(traj.t, float)), "x": pack_array(np.asarray(traj.x, float)),
            "y": pack_array(np.asarray(traj.y, float)), "heading": pack_array(np.asarray(traj.heading, float)),
            "speed": None if traj.speed is None else pack_array(np.asarray(traj.speed, float))}
    message = {"type": "trajectory", "trajectory": body}
    if neighbor_predictions is not None:
        message["neighbor_predictions"] = pack_array(np.asarray(neighbor_predictions, float))
    return message


def trajectory_from(message: dict) -> tuple[Trajectory, np.ndarray | None]:
    body = expect(message, "trajectory").get("trajectory")
    if not isinstance(body, dict):
        raise ProtocolError("trajectory: no trajectory map")
    arrays = {k: unpack_array(body.get(k), f"trajectory.{k}") for k in ("t", "x", "y", "heading")}
    speed = body.get("speed")
    traj = Trajectory(**arrays, frame=body.get("frame", "ego"),
                      speed=None if speed is None else unpack_array(speed, "trajectory.speed"))
    pred = message.get("neighbor_predictions")
    return traj, None if pred is None else unpack_array(pred, "neighbor_predictions")


def observation_config_from(raw: Any) -> ObservationConfig | None:
    if raw is None:
        return None
    try:
        return ObservationConfig(**raw)
    except (TypeError, ValueError) as err:
        raise ProtocolError(f"ready.observation_config: {err}") from None


def parse_address(text: str) -> tuple[str, int]:
    """`HOST:PORT` (IPv6 hosts in brackets: `[::1]:5000`) -> (host, port); ValueError naming what is wrong."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError("needs HOST:PORT")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"port {port!r} must be a number from 1 to 65535")
    if not host or any(c in host for c in "/ @?#"):
        raise ValueError(f"host {host!r} is not a host name or address")
    return host, int(port)
