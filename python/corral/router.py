"""`corral router`: a zenoh router for env servers and learners on several hosts.

Servers join it in client mode (`corral-server serve --zenoh-config
deploy/zenoh/server-router.json5`, its `ROUTER_HOST` set to this host) and learners connect to
it (`RemoteVecEnv([...], connect=["tcp/ROUTER_HOST:7447"])`, `corral train --remote ...
--connect ...`): the same router `zenohd` is, from the eclipse-zenoh package (`pip install
".[remote]"`), so no other install is needed. `tests/python/test_remote.py` runs two servers
and a learner through it on loopback.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any, Sequence

#: zenoh's default router port.
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def open_router(listen: Sequence[str], config: str | None = None) -> Any:
    """A zenoh session in router mode listening on `listen` (no multicast scouting), or the
    one a zenoh JSON5 `config` file describes (with its mode set to router)."""
    try:
        import zenoh
    except ImportError:
        raise RuntimeError('corral router needs the eclipse-zenoh package: pip install ".[remote]"') from None
    conf = zenoh.Config.from_file(config) if config else zenoh.Config()
    conf.insert_json5("mode", '"router"')
    if not config or listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen) or [DEFAULT_LISTEN]))
    if not config:
        conf.insert_json5("scouting/multicast/enabled", "false")
    try:
        return zenoh.open(conf)
    except Exception as e:  # zenoh raises its own ZError
        raise RuntimeError(f"cannot open a zenoh router on {list(listen) or [DEFAULT_LISTEN]}: {e}") from None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral router", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN})")
    p.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 config (TLS, auth, ...); its mode becomes router")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral router`: runs until Ctrl-C or SIGTERM."""
    args = parser().parse_args(argv)
    session = open_router(args.listen, args.zenoh_config)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"corral router: listening on {args.listen or [DEFAULT_LISTEN]} (Ctrl-C stops)", file=sys.stderr, flush=True)
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
