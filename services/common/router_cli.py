"""``a3cqp router`` (a Zenoh router from the eclipse-zenoh package) and ``a3cqp alive``."""

from __future__ import annotations

import argparse
import json
import threading
from pathlib import Path


def add_router_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append",
                        help="endpoint to listen on (repeatable; default: bus.router_endpoint or "
                             "$A3CQP_LISTEN)")
    parser.add_argument("--access", type=Path,
                        help="JSON5/JSON file with extra router config (auth, access_control)")


def prepare_router(args) -> None:
    """A standby's head start: Zenoh and the configuration."""
    import services.common.bus  # noqa: F401
    import services.common.config  # noqa: F401


def main_router(args) -> int:
    from services.common.bus import ENV_LISTEN, env_list, run_router
    from services.common.config import load_config
    from services.common.lifecycle import stop_on_signals

    cfg = load_config(args.config)
    stop = stop_on_signals()
    extra = json.loads(args.access.read_text()) if args.access else None
    listen = args.listen or env_list(ENV_LISTEN) or [cfg.bus.router_endpoint]
    ready = threading.Event()

    def announce() -> None:  # once the session is open, not before: clients connect at once
        if ready.wait():
            print(f"a3cqp router: listening on {', '.join(listen)}", flush=True)

    threading.Thread(target=announce, daemon=True).start()
    run_router(cfg.bus, listen=listen, stop=stop, extra=extra, ready=ready)
    return 0


def add_alive_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("service", help="service name, as in its liveliness token")
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for it")


def main_alive(args) -> int:
    from services.common.bus import Bus
    from services.common.config import load_config

    cfg = load_config(args.config)
    with Bus("probe", cfg, health=False) as bus:
        appeared = threading.Event()
        bus.watch_alive(lambda name, up: up and appeared.set(), service=args.service)
        ok = appeared.wait(args.timeout)
    print(f"{args.service}: {'alive' if ok else 'not alive'}")
    return 0 if ok else 1


