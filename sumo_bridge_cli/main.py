"""`sumo-bridge`: the command line. Bad input is one line on stderr and exit code 2.

Each subcommand is a module of this package with `add_parser(subparsers)` (which sets `func`) and is
listed in SUBCOMMANDS; imports of heavy parts happen inside the commands, so `--help` stays fast.
"""
from __future__ import annotations

import importlib
import sys

from networks.errors import UserError

from .args import Parser, exit_code, install_signal_handlers

SUBCOMMANDS = ["stress", "run", "collect", "train", "render", "replay", "batch", "report", "convert-nuplan", "guidance-eval", "export"]


def build_parser() -> Parser:
    parser = Parser(prog="sumo-bridge", description="Closed-loop SUMO stress-test bench for planners.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"sumo_bridge_cli.{name.replace('-', '_')}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # --help (0) or a usage error (2, its one line already printed)
        return int(done.code or 0)
    install_signal_handlers()
    try:
        return args.func(args)
    except UserError as err:
        print(f"sumo-bridge: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM (sumo_bridge_cli.args.install_signal_handlers)
        code, line = exit_code()
        print(line, file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
