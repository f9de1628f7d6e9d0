"""`--guidance NAME`: the shipped [guidance] presets by name, or any TOML file (no torch import: the batch
grid and the CLI resolve names before anything loads a model)."""
from __future__ import annotations

from pathlib import Path

from networks.errors import UserError

PRESET_DIR = Path(__file__).parent / "presets"


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def guidance_path(value: str | Path, base_dir: Path | None = None) -> Path:
    """The [guidance] file `value` names: a path (relative to base_dir when given) or a preset name."""
    p = Path(value).expanduser()
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    if p.is_file():
        return p.resolve()
    preset = PRESET_DIR / f"{value}.toml"
    if "/" not in str(value) and preset.is_file():
        return preset
    raise UserError(f"guidance file {value} does not exist and is not a preset name; presets: "
                    f"{', '.join(preset_names())}")
