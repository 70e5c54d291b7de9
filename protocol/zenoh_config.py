"""One Zenoh configuration for every command, from the same options everywhere.

    --mode peer|client|router   --connect ENDPOINT (repeatable)   --listen ENDPOINT (repeatable)
    --zenoh-config FILE         --multicast-scouting IFACE
    --secret-file FILE          --no-auth

Decisions:

* Multicast scouting is OFF unless ``--multicast-scouting IFACE`` asks for it (``lo`` keeps it
  on this host, ``auto`` lets Zenoh pick interfaces). This also overrides what a config file
  says, so a stray file never turns discovery on over a real network.
* Secure by default: a peer or client listens only where ``--listen`` or the config file's
  ``listen`` says; without them it listens nowhere (or on ``default_listen``, loopback
  addresses the command chooses), instead of Zenoh's default of a random port on every
  interface - also when a config file without ``listen`` is given. A router listens on
  ``tcp/127.0.0.1:7447`` unless told otherwise (Zenoh's default is every interface).
* Multicast scouting finds peers, but a peer that listens nowhere cannot be connected to.
  So with ``--multicast-scouting lo`` and nothing to listen on, a peer or client listens on a
  free port of 127.0.0.1 (the same reach as the scouting: this host). On another interface
  it is warned about instead: which address to open there is the user's choice.
* Options given on the command line override the same settings of the config file.
* Authenticated by default: every session presents and demands the credentials of one
  secret file (Zenoh user/password; mfrl.protocol.secret): the per-user secret, created on
  first use, unless ``--secret-file`` names another, ``--no-auth`` turns it off, or the
  config file sets up security of its own (user/password, public keys, TLS certificates
  or an access list: then the file's settings are used as they are).
* Listening on every interface (``0.0.0.0``, ``[::]``) is warned about: it is reachable
  from other machines, which is what the secret (or TLS) must then protect.
* Connect retries start at 100 ms and back off to 500 ms, so a restarted simulator is
  reached again within about 0.3 s instead of up to 4 s with Zenoh's defaults.

Sessions must be closed (``with open_session(options) as session:``): a Python process
that still holds a Zenoh callback when it ends hangs at exit.
"""
from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass, field
from typing import Any

import zenoh

from mfrl.protocol.errors import ConfigError, SimulatorUnavailable
from mfrl.protocol.secret import AUTH_HINT, default_secret_path, ensure_secret

log = logging.getLogger(__name__)

MODES = ("peer", "client", "router")
ROUTER_LISTEN = ("tcp/127.0.0.1:7447",)  # a router's default: loopback only
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}


@dataclass(frozen=True)
class ZenohOptions:
    """The shared Zenoh options; ``None`` / empty means "leave Zenoh's (or the file's) value"."""

    mode: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    multicast_scouting: str | bool | None = None  # interface name, "auto" (or True), None/False: off
    default_listen: tuple[str, ...] = ()  # where a peer or client listens if neither option nor file says
    extra: dict[str, Any] = field(default_factory=dict)  # more json5 paths -> values, set last
    secret_file: str | None = None  # the shared secret (None: the per-user one, unless the file sets security)
    auth: bool = True  # False: no authentication (--no-auth)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "ZenohOptions":
        return cls(mode=getattr(args, "mode", None), connect=tuple(args.connect or ()), listen=tuple(args.listen or ()),
                   config_file=args.zenoh_config, multicast_scouting=args.multicast_scouting,
                   secret_file=getattr(args, "secret_file", None), auth=not getattr(args, "no_auth", False))

    @property
    def has_endpoints(self) -> bool:
        """Whether anything tells this session where its peers are."""
        return bool(self.connect or self.listen or self.config_file or self.multicast_scouting)


def add_zenoh_arguments(parser: argparse.ArgumentParser, mode: bool = True) -> None:
    """Add the shared Zenoh options to a command's parser (mfrl-sim, mfrl-learner).

    ``mode=False`` leaves ``--mode`` out, for a command whose mode is fixed (``mfrl-sim router``).
    """
    g = parser.add_argument_group("zenoh")
    if mode:
        g.add_argument("--mode", choices=MODES, default=None,
                       help="Zenoh session mode (default: peer, or the config file's)")
    g.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", "-l", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7448 (repeatable)")
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="Zenoh json5 config file; the options above override it")
    g.add_argument("--multicast-scouting", metavar="IFACE", default=None,
                   help="turn multicast scouting on, on interface IFACE ('lo' for this host only, "
                        "'auto' for Zenoh's choice); it is off otherwise")
    g.add_argument("--secret-file", metavar="FILE", default=None,
                   help="authenticate with the secret in FILE (one line USER:PASSWORD, mode 0600; made if missing); "
                        "default: the per-user secret, made on first use ($MFRL_SECRET_FILE overrides where)")
    g.add_argument("--no-auth", action="store_true",
                   help="no authentication: any process that reaches this session can join (and answer calls)")


def zenoh_config(options: ZenohOptions) -> zenoh.Config:
    """Build the one ``zenoh.Config`` of a process from its options."""
    if options.config_file:
        try:
            conf = zenoh.Config.from_file(options.config_file)
        except Exception as e:  # noqa: BLE001 - zenoh raises ZError for a missing or bad file
            raise ConfigError(f"cannot read the Zenoh config file {options.config_file!r}: {e}") from e
    else:
        conf = zenoh.Config()
    settings: list[tuple[str, Any]] = [("connect/retry", CONNECT_RETRY)]
    if options.mode is not None:
        if options.mode not in MODES:
            raise ConfigError(f"Zenoh mode must be one of {MODES}, got {options.mode!r}")
        settings.append(("mode", options.mode))
    if options.connect:
        settings.append(("connect/endpoints", list(options.connect)))
    if options.listen:
        settings.append(("listen/endpoints", list(options.listen)))
    elif not _file_sets_listen(conf):
        # secure by default: nowhere (a peer, a client) or loopback only (a router), with or
        # without a config file - only an explicit --listen or `listen` in the file goes wider
        mode = options.mode or _file_mode(conf)
        if mode == "router":
            listen = list(ROUTER_LISTEN)
        elif options.default_listen:
            listen = list(options.default_listen)
        elif options.multicast_scouting == "lo":
            listen = [LOOPBACK_ANY_PORT]
        else:
            if options.multicast_scouting:
                log.warning("multicast scouting is on but this session listens nowhere: peers that find it "
                            "cannot connect to it; give --listen ENDPOINT (an address of that interface)")
            listen = []
        settings.append(("listen/endpoints", listen))
    if options.multicast_scouting:
        settings.append(("scouting/multicast/enabled", True))
        if isinstance(options.multicast_scouting, str) and options.multicast_scouting != "auto":
            settings.append(("scouting/multicast/interface", options.multicast_scouting))
    else:
        settings.append(("scouting/multicast/enabled", False))
    auth = _auth_settings(options, conf)
    if auth is not None:
        settings.append(("transport/auth/usrpwd", auth))
    settings.extend(options.extra.items())
    for path, value in settings:
        try:
            conf.insert_json5(path, json.dumps(value))
        except Exception as e:  # noqa: BLE001
            raise ConfigError(f"invalid Zenoh setting {path} = {value!r}: {e}") from e
    _warn_wildcards(conf)
    return conf


# settings by which a config file brings security of its own (then no secret is added)
_SECURITY_PATHS = ("transport/auth/usrpwd", "transport/auth/pubkey", "transport/link/tls/root_ca_certificate",
                   "transport/link/tls/listen_certificate", "transport/link/tls/connect_certificate")


def file_sets_security(conf: zenoh.Config) -> bool:
    """Whether a config sets authentication, TLS certificates or an access list of its own."""
    for path in _SECURITY_PATHS:
        value = json.loads(conf.get_json(path))
        if any(v is not None for v in value.values()) if isinstance(value, dict) else value is not None:
            return True
    return json.loads(conf.get_json("access_control/enabled")) is True


def _auth_settings(options: ZenohOptions, conf: zenoh.Config) -> dict[str, str] | None:
    """The usrpwd settings of this session: the secret's, or None (no auth, or the file's own)."""
    if not options.auth:
        if options.secret_file:
            raise ConfigError("--no-auth and --secret-file contradict each other: give one", key="--no-auth")
        return None
    if options.secret_file is None and options.config_file and file_sets_security(conf):
        return None  # the file's security is used as it is
    return ensure_secret(options.secret_file).usrpwd()


_WILDCARDS = ("/0.0.0.0:", "/[::]:")


def _warn_wildcards(conf: zenoh.Config) -> None:
    """Warn about listening on every interface: other machines reach it."""
    endpoints = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(endpoints, dict):  # per-mode form: {router: [...], peer: [...], client: [...]}
        endpoints = [e for eps in endpoints.values() for e in eps or ()]
    wild = [e for e in endpoints or () if any(w in e for w in _WILDCARDS)]
    if wild:
        log.warning("listening on every interface (%s): other machines can connect; only the shared secret "
                    "(or TLS and an access list) keeps them out - prefer this host's address on the network it "
                    "serves", ", ".join(wild))


_DEFAULT_LISTEN = zenoh.Config().get_json("listen/endpoints")  # Zenoh's per-mode default


def _file_sets_listen(conf: zenoh.Config) -> bool:
    """Whether the config file chose listen endpoints (anything but Zenoh's own default)."""
    return conf.get_json("listen/endpoints") != _DEFAULT_LISTEN


def _file_mode(conf: zenoh.Config) -> str:
    mode = json.loads(conf.get_json("mode") or "null")
    return mode if isinstance(mode, str) else "peer"


def open_session(options: ZenohOptions) -> zenoh.Session:
    """Open a Zenoh session (use it as a context manager so it is always closed)."""
    conf = zenoh_config(options)
    try:
        return zenoh.open(conf)
    except Exception as e:  # noqa: BLE001 - zenoh raises ZError with the reason
        text = str(e).split("  at ")[0]  # (the rest is a source location inside Zenoh)
        if "Unable to connect" in text:  # a client (or a config that says so) reached nothing: exit 3, not 2
            raise SimulatorUnavailable(f"cannot open a Zenoh session ({describe(options)}): {text} - nothing at "
                                       "those endpoints accepted this session: not running, unreachable, or refusing "
                                       f"it (credentials, TLS, access list; {AUTH_HINT})") from e
        raise ConfigError(f"cannot open a Zenoh session ({describe(options)}): {text}") from e


def describe(options: ZenohOptions) -> str:
    """A short human description of where a session connects and listens."""
    parts = [f"mode {options.mode or 'peer'}"]
    if options.connect:
        parts.append("connect " + ", ".join(options.connect))
    if options.listen:
        parts.append("listen " + ", ".join(options.listen))
    elif options.multicast_scouting == "lo" and not options.config_file and options.mode != "router":
        parts.append(f"listen {LOOPBACK_ANY_PORT} (a free port, for the scouting on lo)")
    if options.config_file:
        parts.append(f"config {options.config_file}")
    scouting = options.multicast_scouting
    parts.append("multicast scouting " + ("off" if not scouting else "on" if scouting is True else f"on {scouting}"))
    if not options.auth:
        parts.append("no authentication")
    elif options.secret_file or not options.config_file:
        parts.append(f"secret {options.secret_file or default_secret_path()}")
    return "; ".join(parts)


def reach(options: ZenohOptions) -> str:
    """The ``--connect`` options that reach this session from another command, as printed for users:
    where it listens (an unspecified address becomes this host's name), else where it connects."""
    import socket

    listen = options.listen or (options.default_listen if not options.config_file else ())
    eps = [ep.replace("0.0.0.0", socket.gethostname()).replace("[::]", socket.gethostname())
           for ep in listen] or list(options.connect)
    return " ".join(f"--connect {ep}" for ep in eps)
