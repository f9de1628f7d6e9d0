"""Every file a task reads, shipped by content: no node needs the driver's paths.

A job reads files the user named: its network (and what a converter left beside it), route files, a
`diffusion-X@FILE` checkpoint, a stress scene's adversary `weights`, an ego [guidance] file. The driver
copies each one, once per batch and as soon as the batch is planned, into its cache under the file's
sha256 (`ship`); a task names them by digest and file name (`JobInputs`), never by the driver's path.
Whatever runs the task - a local worker or a Ray worker on another machine - puts each one in its own
cache (`place`, `materialise`): a file already there is used after its sha256 is checked, a missing one
is written from the bytes the engine sent (Ray: the object store) and checked before it is used. A file
whose bytes do not match its digest is a `ShippedFileError`: the batch stops with one line and keeps
the job pending, it is not recorded as a failed run. Editing or deleting an input after the batch was
planned changes nothing the batch runs.
"""
from __future__ import annotations

import os
import shutil
import socket
from dataclasses import dataclass, field
from pathlib import Path

from networks.digests import content_sha256, file_sha256
from networks.errors import UserError

FOLDER = "batch-inputs"
INPUT = "input"  # the error kind of a shipped file that does not match its digest (never stored)


class ShippedFileError(UserError):
    """A shipped file whose bytes are not the ones its task names (or that no engine sent)."""


@dataclass(frozen=True)
class Shipped:
    """A file by content: its sha256 and name. It lies at <cache>/batch-inputs/<folder>/<name>, the folder
    its own digest or, for a file that must lie beside another (a network's drivable area), that one's."""

    sha256: str
    name: str
    folder: str = ""

    def path(self, root: Path | None = None) -> Path:
        root = inputs_root() if root is None else root
        return root / (self.folder or self.sha256)[:16] / Path(self.name).name


@dataclass(frozen=True)
class JobInputs:
    """The files of one task, by content."""

    network: tuple[Shipped, ...]  # the net file first, then the files read beside it
    routes: tuple[Shipped, ...] = ()  # the background demand's route files, in order
    planner: Shipped | None = None  # the checkpoint of `diffusion-X@FILE`
    adversary: Shipped | None = None  # a stress scene's [adversary] weights
    guidance: Shipped | None = None  # the ego's [guidance] file

    def files(self) -> list[Shipped]:
        return [*self.network, *self.routes, *(f for f in (self.planner, self.adversary, self.guidance) if f)]


@dataclass(frozen=True)
class Placed:
    """A task's files on this machine."""

    network: Path
    routes: str | None  # comma-joined, as SceneConfig.routes
    planner: Path | None
    adversary: Path | None
    guidance: Path | None


def inputs_root() -> Path:
    from networks.cache import cache_root

    return cache_root() / FOLDER


def materialise(f: Shipped, data: bytes | None = None) -> Path:
    """`f` in this machine's cache, its sha256 checked: the copy there, or `data` written (atomically)."""
    path = f.path()
    if path.is_file() and file_sha256(path) == f.sha256:
        return path
    if data is None:
        raise ShippedFileError(f"shipped file {f.name} (sha256 {f.sha256[:12]}) is not on {socket.gethostname()} "
                               f"and was not sent, or its copy at {path} was changed")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        got = content_sha256(tmp)
        if got != f.sha256:
            raise ShippedFileError(f"shipped file {f.name}: its bytes on {socket.gethostname()} have sha256 "
                                   f"{got[:12]}, not {f.sha256[:12]} (corrupted in transit?)")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def place(inputs: JobInputs, content: dict[str, bytes] | None = None) -> Placed:
    """Every file of a task on this machine (`content`: bytes by sha256, for those not in the cache yet)."""
    content = content or {}

    def one(f: Shipped | None) -> Path | None:
        return None if f is None else materialise(f, content.get(f.sha256))

    network = [one(f) for f in inputs.network][0]
    routes = ",".join(str(one(f)) for f in inputs.routes) or None
    return Placed(network, routes, one(inputs.planner), one(inputs.adversary), one(inputs.guidance))


@dataclass
class Shipper:
    """The driver's side: each input file copied into its cache once per batch, by content."""

    _done: dict[tuple[Path, str], Shipped] = field(default_factory=dict)

    def ship(self, path: str | Path, beside: Shipped | None = None) -> Shipped:
        """A snapshot of `path` in the cache (`beside`: in the folder of that file, under its own name)."""
        src = Path(path).expanduser().resolve()
        key = (src, beside.sha256 if beside else "")
        if key not in self._done:
            f = Shipped(file_sha256(src), src.name, beside.sha256 if beside else "")
            target = f.path()
            if not (target.is_file() and file_sha256(target) == f.sha256):
                target.parent.mkdir(parents=True, exist_ok=True)
                tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
                shutil.copyfile(src, tmp)
                os.replace(tmp, target)
                materialise(f)  # the copy is what was hashed (a file changed while copied is caught here)
            self._done[key] = f
        return self._done[key]

    def network(self, net: Path) -> tuple[Shipped, ...]:
        """A network file and what the bridge reads beside it (a converted nuPlan map's drivable area)."""
        from networks.nuplan.drivable import drivable_path

        first = self.ship(net)
        side = drivable_path(Path(net))
        return (first, self.ship(side, beside=first)) if side.is_file() else (first,)

    def routes(self, routes: str | None) -> tuple[Shipped, ...]:
        return tuple(self.ship(r) for r in routes.split(",")) if routes else ()
