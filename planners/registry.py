"""Planner names -> planner instances. Built-in names, any `package.module:Class`, or `remote://HOST:PORT`
(a planner served by another process: planners/remote).

A diffusion planner may name another checkpoint: `diffusion-dit@PATH` (a training run's export beside the
shipped weights, in one table).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from networks.errors import UserError
from sumo_bridge.planner import Planner


def _idm() -> Planner:
    from .idm import IDMPlanner

    return IDMPlanner()


def _example() -> Planner:
    from .example import KeepLanePlanner

    return KeepLanePlanner()


def _cruise() -> Planner:
    from .cruise import CruisePlanner

    return CruisePlanner()


def _pdm_closed() -> Planner:
    from .pdm_closed import PDMClosedPlanner

    return PDMClosedPlanner()


def _diffusion(decoder: str) -> Callable[..., Planner]:
    def make(guidance: str | None = None, weights: Path | None = None) -> Planner:
        from .diffusion.planner import DiffusionPlanner, shipped_weights

        if weights is None and not shipped_weights(decoder).is_file():
            raise UserError(f"no shipped weights for diffusion-{decoder} at {shipped_weights(decoder)}; "
                            f"train them with `sumo-bridge train --decoder {decoder} --card ...`")
        if guidance is None:
            return DiffusionPlanner(weights, decoder=decoder)
        from .guidance.planner import GuidedDiffusionPlanner

        return GuidedDiffusionPlanner(weights, decoder=decoder, guidance=guidance)

    return make


BUILTIN: dict[str, Callable[[], Planner]] = {"idm": _idm, "keep-lane": _example, "cruise": _cruise,
                                             "pdm-closed": _pdm_closed, "diffusion-dit": _diffusion("dit"),
                                             "diffusion-ssds": _diffusion("ssds")}


GUIDABLE = ("diffusion-dit", "diffusion-ssds")


class PlannerSpecError(UserError):
    """A planner spec that names no loadable planner (the batch files such a failure under "planner")."""


@dataclass(frozen=True)
class PlannerRef:
    """A planner spec parsed once: a built-in name, a diffusion planner on a checkpoint, or module:Class."""

    spec: str
    base: str  # the built-in name, "package.module:Class", or REMOTE
    weights: Path | None = None  # another checkpoint of a diffusion planner (`diffusion-dit@PATH`)
    address: tuple[str, int] | None = None  # a planner served by another process (`remote://HOST:PORT`)

    @property
    def guidable(self) -> bool:
        """A diffusion planner (on the shipped or another checkpoint): --guidance steers it."""
        return self.base in GUIDABLE

    @property
    def builtin(self) -> bool:
        return self.base in BUILTIN


def parse_planner(spec: str) -> PlannerRef:
    """Check a spec without constructing the planner: a built-in, `diffusion-X@PATH` with the file there, or
    `package.module:Class` that imports and has the class. Every bad spec is a PlannerSpecError."""
    if spec.startswith(REMOTE_SCHEME):
        return _parse_remote(spec)
    base, sep, path = spec.partition("@")
    if sep and base in GUIDABLE:
        weights = Path(path).expanduser()
        if not weights.is_file():
            raise PlannerSpecError(f"planner {spec!r}: no checkpoint file {weights}")
        return PlannerRef(spec, base, weights)
    if spec in BUILTIN:
        return PlannerRef(spec, spec)
    if ":" not in spec:
        raise PlannerSpecError(f"unknown planner {spec!r}; use one of {', '.join(BUILTIN)}, package.module:Class "
                               "or remote://HOST:PORT")
    module_name, _, cls_name = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as err:
        raise PlannerSpecError(f"cannot import planner module {module_name!r}: {err}") from None
    if getattr(module, cls_name, None) is None:
        raise PlannerSpecError(f"module {module_name!r} has no class {cls_name!r}")
    return PlannerRef(spec, spec)


REMOTE, REMOTE_SCHEME = "remote", "remote://"


def _parse_remote(spec: str) -> PlannerRef:
    """`remote://HOST:PORT`, checked by a hello exchange with the server (planners/remote)."""
    from .remote import client, protocol

    try:
        host, port = protocol.parse_address(spec[len(REMOTE_SCHEME):])
    except ValueError as err:
        raise PlannerSpecError(f"planner {spec!r}: {err} (remote://HOST:PORT)") from None
    try:
        client.probe(host, port)
    except OSError as err:
        raise PlannerSpecError(f"planner {spec!r}: no planner server answers at {host}:{port} "
                               f"({err.strerror or err})") from None
    except (protocol.ProtocolError, protocol.RemoteError) as err:
        raise PlannerSpecError(f"planner {spec!r}: the server at {host}:{port} is no planner of this "
                               f"bridge: {err}") from None
    return PlannerRef(spec, REMOTE, address=(host, port))


def split_weights(spec: str) -> tuple[str, Path | None]:
    """`diffusion-dit@PATH` -> ("diffusion-dit", PATH); any other spec -> (spec, None). A missing file is a
    UserError naming it."""
    base, sep, _ = spec.partition("@")
    if not sep or base not in GUIDABLE:
        return spec, None
    ref = parse_planner(spec)
    return ref.base, ref.weights


def is_guidable(spec: str) -> bool:
    """A diffusion planner (on the shipped or another checkpoint): --guidance steers it."""
    return spec.partition("@")[0] in GUIDABLE and (spec in GUIDABLE or "@" in spec)


def planner_checkpoints(spec: str) -> list[Path]:
    """The weight files a planner loads, so a run's identity can cover their content: the shipped weights
    for the diffusion planners; a `package.module:Class` may list its own in a `checkpoints` attribute."""
    if is_guidable(spec):
        from .diffusion.planner import shipped_weights

        base, weights = split_weights(spec)
        return [weights or shipped_weights(base.removeprefix("diffusion-"))]
    if ":" in spec and not spec.startswith(REMOTE_SCHEME):
        module_name, _, cls_name = spec.partition(":")
        cls = getattr(importlib.import_module(module_name), cls_name, None)
        return [Path(p) for p in getattr(cls, "checkpoints", ())]
    return []


def load_planner(spec: str | PlannerRef, guidance: str | None = None) -> Planner:
    """A built-in name or `package.module:Class` (constructed without arguments).

    `guidance`: a TOML file with a [guidance] table, for the diffusion planners only.
    """
    ref = spec if isinstance(spec, PlannerRef) else parse_planner(spec)
    if guidance is not None and not ref.guidable:
        raise UserError(f"--guidance steers the diffusion planners only ({', '.join(GUIDABLE)}), not {ref.spec!r}")
    if ref.guidable:
        return BUILTIN[ref.base](guidance, ref.weights)
    if ref.builtin:
        return BUILTIN[ref.base]()
    if ref.base == REMOTE:
        from .remote.client import RemotePlanner

        return RemotePlanner(*ref.address)
    module_name, _, cls_name = ref.base.partition(":")
    cls = getattr(importlib.import_module(module_name), cls_name)
    try:
        planner = cls()
    except Exception as err:
        raise PlannerSpecError(f"cannot construct planner {ref.spec!r}: {err}") from None
    if not (callable(getattr(planner, "plan", None)) and callable(getattr(planner, "reset", None))):
        raise PlannerSpecError(f"planner {ref.spec!r} needs reset(context) and plan(observation) methods")
    return planner
