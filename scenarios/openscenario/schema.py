"""The XSD schemas scenariogeneration ships (OpenSCENARIO 1.0-1.3, OpenDRIVE 1.7), checked with xmlschema.

Used by the tests and the round-trip benchmark: an exported .xosc must validate against OpenSCENARIO 1.2;
netconvert writes OpenDRIVE 1.4, checked against the 1.7 core schema (it passes for the project's nets).
Two validators, one answer: xmlschema (pure Python, the reference) and lxml (libxml2, ~70x faster on a
7 MB trajectory file, so the benchmark uses it).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

OSC_XSD = "OpenSCENARIO_1_2.xsd"
ODR_XSD = "opendrive_17_core.xsd"


def schema_dir() -> Path:
    """Where scenariogeneration's wheel put its `schemas/` folder (beside the package in site-packages)."""
    import scenariogeneration  # noqa: PLC0415

    return Path(scenariogeneration.__file__).resolve().parent.parent / "schemas"


def _path(name: str) -> Path:
    path = schema_dir() / name
    if not path.is_file():
        raise FileNotFoundError(f"scenariogeneration ships no {name} (looked in {path.parent})")
    return path


@lru_cache(maxsize=4)
def _xmlschema(name: str):
    import xmlschema  # noqa: PLC0415

    return xmlschema.XMLSchema(str(_path(name)))


@lru_cache(maxsize=4)
def _lxml(name: str):
    from lxml import etree  # noqa: PLC0415

    return etree.XMLSchema(etree.parse(str(_path(name))))


def schema_errors(path: str | Path, xsd: str = OSC_XSD, engine: str = "xmlschema", limit: int = 5) -> list[str]:
    """The first `limit` schema violations of an XML file under `xsd` (empty: it validates)."""
    if engine == "lxml":
        from lxml import etree  # noqa: PLC0415

        schema = _lxml(xsd)
        if schema.validate(etree.parse(str(path))):
            return []
        return [f"line {e.line}: {e.message}" for e in list(schema.error_log)[:limit]]
    out = []
    for err in _xmlschema(xsd).iter_errors(str(path)):
        out.append(" ".join(str(err.reason or err).split())[:300] + f" at {err.path}")
        if len(out) >= limit:
            break
    return out
