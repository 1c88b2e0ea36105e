"""Run a Zenoh router from a JSON5 config, for hosts where the ``zenohd`` binary is not installable.

    python deploy/router.py --config deploy/router.json5

A Python session opened in ``router`` mode routes between clients just like zenohd (TLS, user/password
authentication and the access-control list included: they live in the session's config). The process stays
up until SIGINT or SIGTERM, then closes the session. It prints one line ``router <zid> listening on [...]``
once the listeners are bound (scripts and tests wait for it; Zenoh's own log, ``--log`` or ``RUST_LOG``, is
written to stdout as well, so look for that prefix), and warns on stderr when the config is not
secured (no TLS-only listeners, no password dictionary, ACL off). Exit codes: 0 after a signal, 2 for a bad
config, 1 when the session does not open (e.g. the port is taken or a certificate file is unreadable). A
signal ends the process within ``--close-timeout`` seconds even when Zenoh's close stalls on a link (it can:
eclipse-zenoh/zenoh#1267, #2675); the stall is reported on stderr and the exit code stays 0.
Only ``eclipse-zenoh`` is needed on the router host.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading

import zenoh


class RouterConfigError(ValueError):
    """A router config that does not load, or is not in router mode."""


def _json(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


def load_router_config(path: str, listen: list[str] | None = None) -> zenoh.Config:
    """Read ``path`` (JSON5) as a router config; ``listen``, when given, replaces its listen endpoints.

    Raises RouterConfigError for an unreadable or invalid file, or a mode other than ``router``.
    """
    try:
        config = zenoh.Config.from_file(path)
        if listen is not None:
            config.insert_json5("listen/endpoints", json.dumps(listen))
    except zenoh.ZError as exc:
        raise RouterConfigError(f"cannot load the router config {path!r}: {exc}") from None
    mode = _json(config, "mode")
    if mode != "router":
        raise RouterConfigError(f"{path!r} sets mode {mode!r}; a router config needs mode \"router\"")
    return config


def security_warnings(config: zenoh.Config) -> list[str]:
    """What leaves this router open: non-TLS listeners, no password dictionary, ACL disabled, scouting on."""
    warnings = []
    endpoints = _json(config, "listen/endpoints")
    if isinstance(endpoints, dict):  # the per-mode default form {"router": [...], "peer": [...]}
        endpoints = endpoints.get("router", [])
    plain = [e for e in endpoints or [] if not str(e).startswith("tls/")]
    if plain:
        warnings.append(f"listening without TLS on {plain}")
    if not _json(config, "transport/auth/usrpwd/dictionary_file"):
        warnings.append("no user/password dictionary: any client with a valid certificate (or none) may connect")
    if not _json(config, "access_control/enabled"):
        warnings.append("access control is disabled: every client may publish and subscribe anywhere")
    for scouting in ("multicast", "gossip"):
        if _json(config, f"scouting/{scouting}/enabled") is not False:
            warnings.append(f"{scouting} scouting is not disabled")
    return warnings


def close_within(session: zenoh.Session, timeout: float) -> str | None:
    """Close ``session``, waiting at most ``timeout`` seconds; returns why it did not close cleanly, or None."""
    failure: list[str] = []

    def close() -> None:
        try:
            session.close()
        except zenoh.ZError as exc:
            failure.append(f"the session's close failed: {exc}")

    closer = threading.Thread(target=close, name="router-close", daemon=True)
    closer.start()
    closer.join(timeout)
    if closer.is_alive():
        return f"the session did not close within {timeout:g} s"
    return failure[0] if failure else None


def run_router(config: zenoh.Config, stop: threading.Event, close_timeout: float) -> str | None:
    """Open the router session, announce it on stdout, keep it up until ``stop`` is set, then close it.

    Returns what went wrong in the close (see close_within), or None. Raises zenoh.ZError when the session
    does not open.
    """
    session = zenoh.open(config)
    try:
        print(f"router {session.zid()} listening on {_json(config, 'listen/endpoints')}", flush=True)
        # Polled, not one untimed wait: SIGTERM may be delivered to one of Zenoh's threads, and the Python
        # handler then runs only when the main thread next wakes, which an untimed wait never does.
        while not stop.wait(0.2):
            pass
    finally:
        problem = close_within(session, close_timeout)
    return problem


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True, help="the router's JSON5 config (see deploy/make_configs.py)")
    parser.add_argument("--listen", action="append", default=None, help="replace the config's listen endpoints")
    parser.add_argument("--log", default="warn", help="Zenoh log level unless RUST_LOG is set (error ... trace)")
    parser.add_argument(
        "--close-timeout", type=float, default=5.0,
        help="seconds a signal waits for the session to close before the process exits anyway (default 5)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if not args.close_timeout > 0:
        parser.error(f"--close-timeout must be positive, got {args.close_timeout}")
    zenoh.init_log_from_env_or(args.log)
    try:
        config = load_router_config(args.config, args.listen)
    except RouterConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for warning in security_warnings(config):
        print(f"warning: {warning}", file=sys.stderr)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        problem = run_router(config, stop, args.close_timeout)
    except zenoh.ZError as exc:
        print(f"error: the router session did not open: {exc}", file=sys.stderr)
        return 1
    if problem is not None:
        print(f"warning: {problem}; exiting anyway", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(0)  # a stalled close thread could hold the interpreter's shutdown as well
    return 0


if __name__ == "__main__":
    sys.exit(main())
