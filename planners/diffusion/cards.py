"""Model cards as text (no torch): where the shipped weights lie and which version each card names."""
from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
DECODERS = ("dit", "ssds")


def card_version(card_path: str | Path) -> str | None:
    """The `- version: NAME` line of a model card, or None (no card, or a card without one)."""
    path = Path(card_path)
    if not path.is_file():
        return None
    for line in path.read_text().splitlines():
        if line.startswith("- version: "):
            return line.removeprefix("- version: ").strip().strip("`") or None
    return None


def shipped_versions() -> str:
    """The shipped weights' version names, as result.json's versions record them ("dit-v4,ssds-v4")."""
    names = [card_version(WEIGHTS_DIR / f"{d}.md") for d in DECODERS]
    return ",".join(n for n in names if n) or "none"
