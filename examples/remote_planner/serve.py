"""Serve any planner spec to the bridge over the remote planner wire format (docs/remote_planner.md).

    python examples/remote_planner/serve.py --port 5000 --planner idm
    sumo-bridge run --planner remote://127.0.0.1:5000

`--port 0` picks a free port; the server prints `listening on HOST:PORT` once it accepts connections. Each
connection (one per run, one per batch worker) gets its own planner instance, in its own thread.
"""
from __future__ import annotations

import signal
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository's packages, run from anywhere


def main(argv: list[str] | None = None) -> int:
    from sumo_bridge_cli.args import Parser  # one line on stderr and exit 2 for a bad flag

    p = Parser(prog="serve.py", description="Serve a planner spec to sumo-bridge "
                                "(--planner remote://HOST:PORT).")
    p.add_argument("--planner", default="idm", help="any planner spec sumo-bridge takes (default idm)")
    p.add_argument("--port", type=int, default=5000, help="TCP port (0: a free one; default 5000)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; 0.0.0.0: all)")
    p.add_argument("--guidance", default=None, help="guidance preset or TOML for a diffusion planner")
    p.add_argument("--cache", default=None, help="directory for the networks the bridge sends (default: a new "
                                                  "temporary one)")
    args = p.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    from networks.errors import UserError
    from planners.remote.server import serve

    if not 0 <= args.port < 65536:
        print(f"serve.py: error: --port {args.port} must be from 0 to 65535", file=sys.stderr)
        return 2
    try:
        serve(args.planner, args.host, args.port, Path(args.cache) if args.cache else None, args.guidance)
    except UserError as err:
        print(f"serve.py: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"serve.py: error: cannot listen on {args.host}:{args.port}: {err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
