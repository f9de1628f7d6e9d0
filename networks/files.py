"""Reading a project file: whatever is wrong with its bytes becomes one UserError line that names it.

Every reader of a file the project wrote (or a user hands it) wraps its parsing in `reading(path, what)`,
so a truncated, bit-flipped or foreign file is `sumo-bridge: error: <what> <path> is corrupt or
truncated (BadZipFile: ...)`, exit 2, and never a traceback. It lives in the lowest layer so every layer
can use it.
"""
from __future__ import annotations

import json
import pickle
import sqlite3
import tomllib
import xml.sax
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .errors import UserError


def _xml_errors() -> tuple[type[BaseException], ...]:
    """What every XML parser a reader may meet raises on bad bytes: ElementTree (ParseError, a SyntaxError),
    SAX, expat (minidom, pyexpat users) and lxml, which sumolib and scenariogeneration use where it is
    installed (its errors derive from lxml.etree.Error, only the syntax ones from SyntaxError)."""
    import xml.parsers.expat  # noqa: PLC0415

    errors: list[type[BaseException]] = [SyntaxError, xml.sax.SAXException, xml.parsers.expat.ExpatError]
    try:
        import lxml.etree  # noqa: PLC0415

        errors.append(lxml.etree.Error)
    except ImportError:
        pass
    return tuple(errors)


XML_ERRORS = _xml_errors()

# what parsers raise on bad bytes; OSErrors of access (missing, permissions) are told apart below
CORRUPT: tuple[type[BaseException], ...] = (
    OSError, ValueError, KeyError, IndexError, TypeError, EOFError, *XML_ERRORS,
    zipfile.BadZipFile, zlib.error, pickle.UnpicklingError, sqlite3.DatabaseError)
ACCESS: tuple[type[OSError], ...] = (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)


def one_line(err: BaseException, limit: int = 160) -> str:
    """`Type: message` on one line: whitespace collapsed, only the first sentence, at most `limit` chars
    (some messages run to paragraphs, and an empty one must not break the formatting)."""
    text = " ".join(str(err).split()).split(". ")[0]
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _problem(err: BaseException) -> str:
    """What is wrong, as specific as the exception allows."""
    if isinstance(err, UnicodeDecodeError):
        return "is not UTF-8 text"
    if isinstance(err, tomllib.TOMLDecodeError):
        return "is not valid TOML"
    if isinstance(err, json.JSONDecodeError):
        return "is not valid JSON"
    if isinstance(err, XML_ERRORS):
        return "is not well-formed XML"
    return "is corrupt or truncated"


def bad_file(path: str | Path, what: str, problem: str, hint: str = "") -> UserError:
    """`<what> <path> <problem>[; <hint>]` as a UserError (one line)."""
    return UserError(f"{what} {path} {problem}" + (f"; {hint}" if hint else ""))


def file_error(path: str | Path, what: str, err: BaseException, hint: str = "") -> UserError:
    """The UserError for `err` raised while reading `path` (a missing or unreadable file, or bad bytes)."""
    if isinstance(err, ACCESS):
        return UserError(f"cannot read {what} {path}: {err.strerror or one_line(err)}")
    return bad_file(path, what, f"{_problem(err)} ({one_line(err)})", hint)


@contextmanager
def reading(path: str | Path, what: str, hint: str = "") -> Iterator[None]:
    """Turn any parse or read failure inside the block into a UserError naming `path` (UserErrors pass)."""
    try:
        yield
    except UserError:
        raise
    except CORRUPT as err:
        raise file_error(path, what, err, hint) from None


def read_text(path: str | Path, what: str, hint: str = "") -> str:
    """The file as UTF-8 text; unreadable or not UTF-8 is a UserError naming it."""
    with reading(path, what, hint):
        return Path(path).read_text(encoding="utf-8")


def load_json(path: str | Path, what: str, hint: str = "") -> Any:
    """Parsed JSON; the caller checks the structure (see `expect`), this only names bad bytes."""
    with reading(path, what, hint):
        return json.loads(Path(path).read_text(encoding="utf-8"))


def load_toml(path: str | Path, what: str, hint: str = "") -> dict[str, Any]:
    """Parsed TOML (UTF-8, as the TOML spec requires); invalid TOML or bytes are a UserError naming it."""
    with reading(path, what, hint):
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))


def expect(ok: bool, path: str | Path, what: str, problem: str, hint: str = "") -> None:
    """A structural check of a parsed file (wrong type, missing key): UserError unless `ok`."""
    if not ok:
        raise bad_file(path, what, problem, hint)


NPZ_MAGIC = b"PK\x03\x04"  # an .npz is a zip archive
SQLITE_MAGIC = b"SQLite format 3\x00"


def expect_magic(path: str | Path, magic: bytes, what: str, kind: str, hint: str = "") -> None:
    """The file starts as files of its kind do: random bytes get 'is not <kind>', not a parser's guess
    (numpy calls them pickled data)."""
    with reading(path, what, hint), open(path, "rb") as fh:
        head = fh.read(len(magic))
    expect(head == magic, path, what, "is empty" if not head else f"is not {kind}", hint)


def check_xml(path: str | Path, root: str | None, what: str, hint: str = "") -> Path:
    """Cheap sanity check of a (possibly large) XML file: readable, its first element is <root> (any, for
    None), and it is not truncated (the closing tag is in its last bytes; where it is not - a self-closing
    root, a long comment after it - the whole file is parsed to tell). Not a full parse: bit flips inside pass."""
    import gzip  # noqa: PLC0415
    import xml.etree.ElementTree as ET  # noqa: PLC0415

    path = Path(path)
    gz = path.name.endswith(".gz")
    with reading(path, what, hint):
        expect(path.stat().st_size > 0, path, what, "is empty", hint)
        with (gzip.open(path, "rb") if gz else open(path, "rb")) as fh:
            _event, first = next(ET.iterparse(fh, events=("start",)), (None, None))
        expect(first is not None, path, what, "holds no XML element", hint)
        if root is not None and first.tag != root:
            raise bad_file(path, what, f"has root <{first.tag}>, expected <{root}>", hint)
        if not gz:
            with open(path, "rb") as fh:
                fh.seek(max(0, path.stat().st_size - 256))
                whole = f"</{first.tag}>".encode() in fh.read()
            if not whole:
                try:
                    ET.parse(path)
                except ET.ParseError as err:
                    raise bad_file(path, what, f"is truncated (no closing </{first.tag}>: {one_line(err)})",
                                   hint) from None
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write via a temporary file and a rename: a reader, or a crash, never sees half a file."""
    import os

    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path
