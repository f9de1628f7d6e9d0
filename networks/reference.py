"""A network as the user names it, parsed once at the edge: a preset, a SUMO network, a road to import, a
SUMO configuration or a nuPlan map region. Every later layer takes the parsed value, never the string."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from networks.errors import UserError

PRESET, NET, IMPORT, SUMOCFG, NUPLAN = "preset", "net", "import", "sumocfg", "nuplan"


@dataclass(frozen=True)
class NetworkRef:
    kind: str  # PRESET, NET, IMPORT, SUMOCFG or NUPLAN
    text: str  # the preset's name, or the file's absolute path (a nuPlan map's with its @crop)

    @classmethod
    def parse(cls, text: str | Path, base: Path | None = None) -> "NetworkRef":
        """Classify `text` and check it without building anything: a preset must exist, a file must be there
        (a .net.xml must look whole), a nuPlan crop must be well formed. Relative paths are taken from
        `base` (else the working directory) and made absolute."""
        from networks.presets import NET_SUFFIXES, PRESETS, check_net_file  # noqa: PLC0415 - presets import us

        text = str(text)
        if text in PRESETS:
            return cls(PRESET, text)
        if text.endswith(NET_SUFFIXES):
            return cls(NET, str(check_net_file(_absolute(text, base))))
        from networks.imports import import_kind  # noqa: PLC0415
        from networks.sumocfg import is_sumocfg  # noqa: PLC0415

        for kind, matches in ((IMPORT, import_kind(text)), (SUMOCFG, is_sumocfg(text))):
            if matches:
                path = _absolute(text, base)
                if not path.is_file():
                    raise UserError(f"network file not found: {path}")
                return cls(kind, str(path))
        from networks.nuplan.spec import is_nuplan_spec, parse_spec  # noqa: PLC0415 - pyogrio only when needed

        if is_nuplan_spec(text):
            parse_spec(text)
            path_text, at, crop = text.partition("@")
            path = _absolute(path_text, base)
            if not path.is_file():
                raise UserError(f"nuPlan map not found: {path}")
            return cls(NUPLAN, f"{path}{at}{crop}")
        raise UserError(f"unknown network {text!r}: expected a preset ({', '.join(PRESETS)}), a .net.xml, .osm, "
                        ".xodr or .sumocfg path or a nuPlan map MAP.gpkg@X,Y,R")

    @property
    def is_file(self) -> bool:
        """Named by a file (its content is its identity), not by a preset's or a region's name."""
        return self.kind in (NET, IMPORT, SUMOCFG)

    def resolve(self) -> Path:
        """The SUMO network to load: a preset built, a road imported, a map converted (each cached)."""
        if self.kind == PRESET:
            from networks.presets import build_preset  # noqa: PLC0415

            return build_preset(self.text)
        if self.kind == NET:
            return Path(self.text)
        if self.kind == SUMOCFG:
            from networks.sumocfg import config_net  # noqa: PLC0415

            return NetworkRef.parse(config_net(self.text)).resolve()
        if self.kind == IMPORT:
            from networks.imports import convert_import  # noqa: PLC0415

            return convert_import(self.text)
        from networks.nuplan.spec import resolve_nuplan  # noqa: PLC0415

        return resolve_nuplan(self.text)

    def __str__(self) -> str:
        return self.text


def _absolute(text: str, base: Path | None) -> Path:
    path = Path(text).expanduser()
    if not path.is_absolute():
        path = (base if base is not None else Path.cwd()) / path
    return path.resolve()
