"""Content-addressed cache for generated networks.

Entries are keyed by a hash of (kind, generator version, SUMO version, parameters), so the same
parameters build once. Each entry is built in a private temp dir and renamed into place, which is
atomic: two processes racing on the same key both succeed and one result wins.

An entry records the size and sha256 of each file it holds (params.json "files"), and is checked
against them on every hit (once per process and file version): a truncated or overwritten entry
(a full disk, a killed copy, a bit flip) is rebuilt with one warning line instead of failing the
run in a parser. An entry of an earlier version, without the record, has its network file parsed to
its end once and, when whole, gets the record.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

from .digests import content_sha256
from .errors import UserError, warn

CACHE_ENV = "SUMO_BRIDGE_CACHE"
MANIFEST = "params.json"


def cache_root() -> Path:
    """$SUMO_BRIDGE_CACHE if set, else the platform's user cache dir for sumo-bridge."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    import platformdirs  # noqa: PLC0415 - only needed without the override

    return Path(platformdirs.user_cache_dir("sumo-bridge"))


def sumo_version() -> str:
    """Version of the installed SUMO wheel: netconvert output may differ between versions."""
    for dist in ("eclipse-sumo", "sumo"):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return "unknown"


def cache_key(kind: str, params: dict[str, Any], version: int) -> str:
    """Stable short hash of what produces an entry."""
    blob = json.dumps(
        {"kind": kind, "version": version, "sumo": sumo_version(), "params": params},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def entry_dir(kind: str, params: dict[str, Any], version: int) -> Path:
    """Where the entry for these parameters lives (whether or not it is built yet)."""
    return cache_root() / "networks" / f"{kind}-{cache_key(kind, params, version)}"


def entry_hint(path: str | Path) -> str:
    """For a message about a file: where it is a cache entry, how to make it anew ("" elsewhere)."""
    try:
        rel = Path(path).resolve().relative_to((cache_root() / "networks").resolve())
    except (ValueError, OSError):
        return ""
    return f"it is a cache entry: remove {cache_root() / 'networks' / rel.parts[0]} and run again to rebuild it"


def _record(entry: Path) -> dict[str, dict[str, Any]]:
    """Size and sha256 of every file of an entry (but its manifest), by path within it."""
    return {str(p.relative_to(entry)): {"size": p.stat().st_size, "sha256": content_sha256(p)}
            for p in sorted(entry.rglob("*")) if p.is_file() and p.name != MANIFEST}


_VERIFIED: set[tuple[str, int, int]] = set()  # (file, size, mtime_ns) found whole in this process


def entry_problem(entry: Path, filename: str) -> str | None:
    """Why the cache entry cannot be used (None: it can): a file missing, or not what was built."""
    from .files import CORRUPT  # noqa: PLC0415

    try:
        meta = json.loads((entry / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        meta = None
    files = meta.get("files") if isinstance(meta, dict) else None
    if not isinstance(files, dict) or filename not in files:  # an entry of an earlier version, never checked
        return _check_legacy(entry, filename, meta)
    for name, want in files.items():
        path = entry / name
        try:
            st = path.stat()
            key = (str(path), st.st_size, st.st_mtime_ns)
            if key in _VERIFIED:
                continue
            if not isinstance(want, dict) or st.st_size != want.get("size"):
                built = want.get("size") if isinstance(want, dict) else "?"
                return f"{name} is {st.st_size} bytes, {built} when it was built (truncated or overwritten)"
            if content_sha256(path) != want.get("sha256"):
                return f"{name} changed since it was built (corrupt)"
        except FileNotFoundError:
            return f"{name} is missing"
        except CORRUPT as err:
            return f"{name} cannot be read ({type(err).__name__}: {err})"
        _VERIFIED.add(key)
    return None


def _check_legacy(entry: Path, filename: str, meta: Any) -> str | None:
    """An entry without a record: its network file parsed to its end once; if whole, the record is added."""
    import xml.etree.ElementTree as ET  # noqa: PLC0415

    from .files import CORRUPT, check_xml, one_line, write_text_atomic  # noqa: PLC0415

    target = entry / filename
    if not target.is_file():
        return f"{filename} is missing"
    if target.name.endswith(".xml"):
        try:
            check_xml(target, None, filename)
            for _event, el in ET.iterparse(target):  # streamed: a city's network need not fit twice in memory
                el.clear()
        except UserError as err:  # '<filename> <path> <what is wrong>'
            return f"{filename} {str(err).removeprefix(f'{filename} {target} ')}"
        except CORRUPT as err:
            return f"{filename} is not whole XML ({one_line(err)})"
    if isinstance(meta, dict):
        try:
            write_text_atomic(entry / MANIFEST, json.dumps({**meta, "files": _record(entry)}, indent=2))
        except OSError:  # a read-only cache: checked again next time
            pass
    return None


def _discard(entry: Path) -> None:
    """Move a bad entry aside (atomic, so a racing reader never sees half of it), then remove it."""
    aside = entry.with_name(f".{entry.name}.bad-{os.getpid()}")
    try:
        os.rename(entry, aside)
    except OSError:  # gone already (another process is rebuilding it), or not ours to move
        return
    shutil.rmtree(aside, ignore_errors=True)


def cached_build(
    kind: str,
    params: dict[str, Any],
    version: int,
    filename: str,
    build: Callable[[Path], None],
) -> Path:
    """Return ``<entry>/<filename>``, calling ``build(tmp_dir)`` to write it only on a cache miss."""
    final = entry_dir(kind, params, version)
    target = final / filename
    if final.is_dir():
        problem = entry_problem(final, filename)
        if problem is None:
            return target
        warn(f"network cache entry {final}: {problem}; rebuilding it")
        _discard(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    try:
        build(tmp)
        if not (tmp / filename).is_file():
            raise RuntimeError(f"network builder for {kind} did not write {filename}")
        files = _record(tmp)
        (tmp / MANIFEST).write_text(json.dumps(
            {"kind": kind, "version": version, "sumo": sumo_version(), "params": params, "files": files}, indent=2))
        try:
            os.rename(tmp, final)
        except OSError:
            if not target.is_file():  # not a lost race: a real failure
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return target
