"""What every CLI bad-input test checks: exit 2 and one line on stderr that names the problem."""
from __future__ import annotations

from sumo_bridge_cli.main import main


def one_line_error(capsys, argv: list[str], *words: str) -> str:
    assert main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("sumo-bridge: error:") and "Traceback" not in err[0], err
    for w in words:
        assert w in err[0], err[0]
    return err[0]
