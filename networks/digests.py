"""Content digests: every cache and identity names a file by what it holds, never by where it lies."""
from __future__ import annotations

import functools
import gzip
import hashlib
import re
from pathlib import Path

_COMMENT = re.compile(rb"<!--.*?-->", re.S)


def net_digest(path: str | Path) -> str:
    """sha256 of a network file without XML comments (netconvert's dated header), gzip or plain."""
    path = Path(path)
    data = path.read_bytes()
    if path.name.endswith(".gz"):
        data = gzip.decompress(data)
    return hashlib.sha256(_COMMENT.sub(b"", data)).hexdigest()


def routes_digest(routes: str) -> str:
    """sha256 over comma-separated route files' contents, in order."""
    h = hashlib.sha256()
    for name in routes.split(","):
        h.update(Path(name).read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def file_sha256(path: str | Path) -> str:
    """sha256 of a file's content (weights): hashed once per process for each size and modification time."""
    p = Path(path)
    st = p.stat()
    return _sha256(str(p.resolve()), st.st_size, st.st_mtime_ns)


def content_sha256(path: str | Path) -> str:
    """sha256 of a file's bytes, read now (for checking a file that may have changed under the same mtime)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@functools.lru_cache(maxsize=64)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    return content_sha256(path)
