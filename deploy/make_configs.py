"""Generate a secured multi-host HAVEN deployment: certificates, passwords, the router config and its ACL,
and one client config per host.

    python deploy/make_configs.py                       # single-machine demo on 127.0.0.1 (the defaults)
    python deploy/make_configs.py --router-host 10.0.0.5 --actors hostb hostc --install-dir /etc/haven

writes into ``--out`` (default ``deploy/secrets``, git-ignored):

- the TLS material of deploy/make_certs.py (a CA, the router's certificate, one client certificate per user);
- ``credentials.txt``: the router's ``user:password`` dictionary (fresh random passwords, mode 0600);
- ``router.json5``: router mode, listening on ``tls/<listen-host>:<port>`` only, mutual TLS, user/password
  authentication, and an access-control list (default deny) that lets each actor user publish only under
  its own actor ids and only the learner publish weights (see :func:`access_control`);
- ``learner.json5`` and ``<actor>.json5``: client mode, connecting to ``tls/<router-host>:<port>`` with that
  user's certificate and password (mode 0600).

Every config has multicast and gossip scouting off and only the ``tls`` protocol enabled. File paths inside
the configs point into ``--install-dir`` (default: ``--out`` as given, so a relative default means "run from
the repository root"); copy each host its files and keep that layout. Re-running re-issues every leaf
certificate and password (the CA is kept): redistribute the files afterwards.

Actor users and ids: an actor user ``hostb`` may publish transitions and episodes and hold liveliness tokens
only for actor ids ``hostb-<anything>``, which is what ``python -m actors --train --actor-id hostb`` produces
(``hostb-0``, ``hostb-1``, ..., ``hostb-0-eval``). User names are letters, digits and '_' (no '-'), so no
user's id prefix can cover another's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import secrets
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as `python deploy/make_configs.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common.wire import Keys  # noqa: E402
from deploy.make_certs import DEFAULT_ROUTER_HOSTS, make_certs, write_file_atomic  # noqa: E402

LEARNER_USER = "learner"
DEFAULT_NAMESPACE = "haven/default"
DEFAULT_PORT = 7447
DEFAULT_ACTORS = ("hostb", "hostc")
DEFAULT_OUT = "deploy/secrets"

_ACTOR_USER_RE = re.compile(r"[A-Za-z0-9_]{1,48}")
_RESERVED = {LEARNER_USER, "router", "ca", "credentials"}


@dataclasses.dataclass(frozen=True)
class Deployment:
    """What :func:`make_deployment` wrote."""

    out_dir: Path
    router_config: Path
    learner_config: Path
    actor_configs: dict[str, Path]
    """actor user -> its client config."""
    credentials: Path
    endpoint: str
    """The endpoint clients dial, e.g. ``tls/127.0.0.1:7447``."""


def validate_actor_user(name: object) -> str:
    """Return ``name`` if it can name an actor user (1-48 of ``[A-Za-z0-9_]``, not a reserved name)."""
    if not isinstance(name, str) or not _ACTOR_USER_RE.fullmatch(name) or name in _RESERVED:
        raise ValueError(
            f"actor user {name!r} is not allowed: use 1 to 48 letters, digits or '_' (no '-', so one user's "
            f"actor ids '<user>-N' never cover another's), and none of {sorted(_RESERVED)}"
        )
    return name


def _rule(rule_id: str, messages: Sequence[str], flow: str, key_exprs: Sequence[str]) -> dict[str, Any]:
    return {
        "id": rule_id, "permission": "allow", "flows": [flow], "messages": list(messages), "key_exprs": list(key_exprs)
    }  # fmt: skip


def access_control(namespace: str, actors: Sequence[str]) -> dict[str, Any]:
    """The router's ACL: default deny, then exactly what common/link.py declares, per subject.

    Flows are as seen by the router: ``ingress`` = from that client, ``egress`` = to it. A subject is a
    user name AND the same certificate common name (both must match). Every rule here was found necessary
    by removing it and watching a path of the link break (declaration rules are what lets a publisher see a
    matching subscriber at all). Liveliness tokens, queries and replies are separate message kinds.
    """
    keys = Keys(namespace)
    ns = keys.namespace
    users = [validate_actor_user(a) for a in actors]
    if len(set(users)) != len(users):
        raise ValueError(f"duplicate actor users in {list(actors)}")
    learner_rules = [
        _rule("learner publishes weights and stats", ["put"], "ingress", [keys.weights, keys.stats_learner]),
        _rule("learner subscribes to transitions and episodes", ["declare_subscriber"], "ingress",
              [keys.transitions_all, keys.episodes_all]),
        _rule("learner watches actors' liveliness", ["declare_liveliness_subscriber"], "ingress",
              [keys.alive_actor_all]),
        _rule("learner holds its liveliness token", ["liveliness_token"], "ingress", [keys.alive_learner]),
        _rule("learner serves the latest weights", ["declare_queryable", "reply"], "ingress", [keys.weights_latest]),
        _rule("learner receives transitions and episodes", ["put"], "egress",
              [keys.transitions_all, keys.episodes_all]),
        _rule("learner receives weights queries", ["query"], "egress", [keys.weights_latest]),
        _rule("learner sees actors' liveliness", ["liveliness_token"], "egress", [keys.alive_actor_all]),
        _rule("learner sees subscribers to weights and stats", ["declare_subscriber"], "egress",
              [keys.weights, keys.stats_learner]),
    ]  # fmt: skip
    actor_rules = [
        _rule("actors subscribe to weights", ["declare_subscriber"], "ingress", [keys.weights]),
        _rule("actors watch the learner's liveliness", ["declare_liveliness_subscriber"], "ingress",
              [keys.alive_learner]),
        _rule("actors ask for the latest weights", ["query"], "ingress", [keys.weights_latest]),
        _rule("actors receive weights", ["put"], "egress", [keys.weights]),
        _rule("actors receive the latest weights", ["reply"], "egress", [keys.weights_latest]),
        _rule("actors see the learner's liveliness", ["liveliness_token"], "egress", [keys.alive_learner]),
        _rule("actors see the learner's subscribers", ["declare_subscriber"], "egress",
              [keys.transitions_all, keys.episodes_all]),
    ]  # fmt: skip
    rules = learner_rules + actor_rules
    subjects = [{"id": LEARNER_USER, "usernames": [LEARNER_USER], "cert_common_names": [LEARNER_USER]}]
    policies = [{"id": LEARNER_USER, "subjects": [LEARNER_USER], "rules": [r["id"] for r in learner_rules]}]
    for user in users:
        own = [
            # `$*` matches within one chunk: the user's ids `user-0`, `user-1`, `user-0-eval`, ...
            _rule(f"{user} publishes under its own ids", ["put"], "ingress",
                  [f"{ns}/transitions/{user}-$*", f"{ns}/episodes/{user}-$*"]),
            _rule(f"{user} holds its own liveliness tokens", ["liveliness_token"], "ingress",
                  [f"{ns}/alive/actor/{user}-$*"]),
        ]  # fmt: skip
        rules += own
        subjects.append({"id": user, "usernames": [user], "cert_common_names": [user]})
        policies.append({"id": user, "subjects": [user], "rules": [r["id"] for r in own + actor_rules]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _no_scouting() -> dict[str, Any]:
    return {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def router_config(
    *, listen: Sequence[str], ca: str, cert: str, key: str, dictionary: str, namespace: str, actors: Sequence[str]
) -> dict[str, Any]:
    """A router that accepts only mutual-TLS clients with a password from ``dictionary``, behind the ACL."""
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": []},
        "scouting": _no_scouting(),
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": ca,
                    "listen_certificate": cert,
                    "listen_private_key": key,
                    "enable_mtls": True,
                    "close_link_on_expiration": True,
                },
            },
            "auth": {"usrpwd": {"dictionary_file": dictionary}},
        },
        "access_control": access_control(namespace, actors),
    }


def client_config(*, connect: Sequence[str], ca: str, cert: str, key: str, user: str, password: str) -> dict[str, Any]:
    """A client that reaches the router only over TLS, verifying it with ``ca``, as ``user``."""
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "listen": {"endpoints": []},
        "scouting": _no_scouting(),
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": ca,
                    "connect_certificate": cert,
                    "connect_private_key": key,
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                    "close_link_on_expiration": True,
                },
            },
            "auth": {"usrpwd": {"user": user, "password": password}},
        },
    }


def render(config: dict[str, Any], title: str) -> str:
    """JSON5 text (plain JSON plus a comment header) that ``zenoh.Config.from_file`` reads."""
    header = (
        f"// {title}\n"
        "// Generated by deploy/make_configs.py (see deploy/README.md); relative paths resolve against the cwd.\n"
    )
    return header + json.dumps(config, indent=2) + "\n"


def default_router_text() -> str:
    """The text of the shipped deploy/router.json5: what ``make_configs.py`` writes with every default."""
    listen = [f"tls/{DEFAULT_ROUTER_HOSTS[0]}:{DEFAULT_PORT}"]
    return _router_text(DEFAULT_OUT, listen, DEFAULT_NAMESPACE, DEFAULT_ACTORS)


def _router_text(install: str, listen: Sequence[str], namespace: str, actors: Sequence[str]) -> str:
    config = router_config(
        listen=listen, ca=f"{install}/ca.pem", cert=f"{install}/router.pem", key=f"{install}/router-key.pem",
        dictionary=f"{install}/credentials.txt", namespace=namespace, actors=actors,
    )  # fmt: skip
    return render(config, f"HAVEN Zenoh router: namespace {namespace}, actor users {', '.join(actors) or 'none'}")


def make_deployment(
    out_dir: str | Path = DEFAULT_OUT,
    actors: Sequence[str] = DEFAULT_ACTORS,
    *,
    namespace: str = DEFAULT_NAMESPACE,
    router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS,
    port: int = DEFAULT_PORT,
    listen_host: str = "",
    install_dir: str = "",
) -> Deployment:
    """Write certificates, credentials, the router config and every client config into ``out_dir``.

    ``router_hosts[0]`` is the address clients dial (all of them go into the router certificate);
    ``listen_host`` (default ``router_hosts[0]``) is the one interface the router listens on; ``install_dir``
    (default ``out_dir`` as given) is where the files will sit on each host. Raises ValueError for a bad
    actor user, namespace or port.
    """
    users = [validate_actor_user(a) for a in actors]
    Keys(namespace)  # validates the namespace before anything is written
    if not router_hosts:
        raise ValueError("give at least one router host")
    if not 0 < port < 65536:
        raise ValueError(f"port must be in 1..65535, got {port}")
    out = Path(out_dir)
    install = install_dir or str(out_dir)

    def host(h: str) -> str:
        return f"[{h}]" if ":" in h else h  # an IPv6 address in an endpoint needs brackets

    listen = [f"tls/{host(listen_host or router_hosts[0])}:{port}"]
    endpoint = f"tls/{host(router_hosts[0])}:{port}"
    make_certs(out, [LEARNER_USER, *users], router_hosts)
    passwords = {user: secrets.token_urlsafe(24) for user in [LEARNER_USER, *users]}
    credentials = out / "credentials.txt"
    write_file_atomic(credentials, "".join(f"{u}:{p}\n" for u, p in passwords.items()).encode(), 0o600)
    router_path = out / "router.json5"
    write_file_atomic(router_path, _router_text(install, listen, namespace, users).encode(), 0o644)
    client_paths: dict[str, Path] = {}
    for user, password in passwords.items():
        config = client_config(
            connect=[endpoint], ca=f"{install}/ca.pem", cert=f"{install}/{user}.pem", key=f"{install}/{user}-key.pem",
            user=user, password=password,
        )  # fmt: skip
        role = "learner" if user == LEARNER_USER else f"actor user {user} (run: python -m actors --train --actor-id {user})"
        path = out / f"{user}.json5"
        write_file_atomic(path, render(config, f"HAVEN Zenoh client: {role}, namespace {namespace}").encode(), 0o600)
        client_paths[user] = path
    learner_path = client_paths.pop(LEARNER_USER)
    return Deployment(out, router_path, learner_path, client_paths, credentials, endpoint)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    parser.add_argument("--actors", nargs="*", default=list(DEFAULT_ACTORS), help="actor users, one per actor host")
    parser.add_argument(
        "--namespace", default=DEFAULT_NAMESPACE, help="the run's key namespace (the learner's and actors' --namespace)"
    )
    parser.add_argument(
        "--router-host", action="append", default=None,
        help="address clients dial to reach the router (repeat for more names in its certificate; the first is "
        f"used in the client configs); default {' and '.join(DEFAULT_ROUTER_HOSTS)}",
    )  # fmt: skip
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"router TLS port (default {DEFAULT_PORT})")
    parser.add_argument(
        "--listen-host", default="", help="the interface the router listens on (default: the first --router-host)"
    )
    parser.add_argument("--install-dir", default="", help="where the files will live on each host (default: --out)")
    args = parser.parse_args(argv)
    try:
        dep = make_deployment(
            args.out, args.actors, namespace=args.namespace, router_hosts=args.router_host or DEFAULT_ROUTER_HOSTS,
            port=args.port, listen_host=args.listen_host, install_dir=args.install_dir,
        )  # fmt: skip
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"router config {dep.router_config} (clients dial {dep.endpoint}); learner {dep.learner_config}; "
          f"actors: {', '.join(str(p) for p in dep.actor_configs.values()) or 'none'}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
