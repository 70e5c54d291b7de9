"""The shared secret that authenticates every Zenoh session of one deployment.

Anchors: Jupyter's token and Redis's protected mode. Without it, any process of any user
of the host that can open a TCP connection to 127.0.0.1 could join the Zenoh network of a
campaign, announce a simulator instance and answer the learner's calls with forged
failures (reply validation cannot tell an answer within the bounds from a real one).

So every session the project opens authenticates with Zenoh's user/password extension
(``transport/auth/usrpwd``), from one secret file: one line ``mfrl:PASSWORD``, which is
also the dictionary Zenoh checks incoming connections against. Both sides of every
connection must hold the same file; a session without it (or with another) is refused by
Zenoh before it can declare or answer anything, in both directions (measured:
tests/test_auth.py).

* The **per-user secret** (``default_secret_path``: ``$MFRL_SECRET_FILE``, else
  ``$XDG_CONFIG_HOME/mfrl-falsify/secret``, else ``~/.config/mfrl-falsify/secret``) is
  created on first use, mode 0600 in a folder of mode 0700, so every command of one user
  on one host shares it with nothing to set up.
* ``run_secret`` makes a **per-run secret** in a private temporary folder (``mfrl-learner
  demo`` and its services use one).
* A secret file that others may read is refused (as ssh refuses a private key): whoever
  reads it can join.
"""
from __future__ import annotations

import os
import secrets
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

from mfrl.protocol.errors import ConfigError

USER = "mfrl"  # the user name of every session; the password is the secret
ENV_VAR = "MFRL_SECRET_FILE"  # overrides the per-user path (containers, services of a supervisor)
SECRET_BYTES = 32  # 256 bits, written as 64 hex digits
# what a refused connection most often is on one host: the two sides hold different secrets
AUTH_HINT = ("both sides need the same secret file: the per-user one unless --secret-file names another, "
             "or --no-auth on both; docs/security.md")


@dataclass(frozen=True)
class Secret:
    """The credentials of one secret file: Zenoh's ``usrpwd`` settings come from it."""

    path: Path
    user: str
    password: str

    def usrpwd(self) -> dict[str, str]:
        """The ``transport/auth/usrpwd`` settings: present these credentials, accept only these."""
        return {"user": self.user, "password": self.password, "dictionary_file": str(self.path)}


def default_secret_path() -> Path:
    """Where the per-user secret lives (``$MFRL_SECRET_FILE`` first)."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "mfrl-falsify" / "secret"


def _create(path: Path) -> None:
    """Write a fresh secret at ``path`` unless one is there (two first uses at once: one wins)."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".secret-", dir=path.parent)  # mode 0600
    try:
        with os.fdopen(fd, "w") as f:
            f.write(f"{USER}:{secrets.token_hex(SECRET_BYTES)}\n")
            f.flush()
            os.fsync(f.fileno())
        try:
            os.link(tmp, path)  # atomic, and never replaces a secret another process made first
        except FileExistsError:
            pass
    finally:
        os.unlink(tmp)


def read_secret(path: str | Path) -> Secret:
    """The secret at ``path``: one ``user:password`` line, readable by its owner only."""
    path = Path(path).expanduser()
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"cannot read the secret file {str(path)!r}: {e.strerror or e}", key="--secret-file") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"the secret file {str(path)!r} is open to other users (mode {stat.S_IMODE(mode):04o}); "
                          f"whoever reads it can join the deployment: chmod 600 {path}", key="--secret-file")
    lines = [line for line in text.splitlines() if line.strip()]
    user, sep, password = (lines[0].strip() if len(lines) == 1 else "").partition(":")
    if not (sep and user and password) or any(c.isspace() for c in user + password):
        raise ConfigError(f"the secret file {str(path)!r} must hold one line USER:PASSWORD (no spaces); "
                          "delete it to have a new one made", key="--secret-file")
    return Secret(path, user, password)


def ensure_secret(path: str | Path | None = None) -> Secret:
    """The secret at ``path`` (default: the per-user one), created on first use."""
    path = default_secret_path() if path is None else Path(path).expanduser()
    if not path.exists():
        try:
            _create(path)
        except OSError as e:
            raise ConfigError(f"cannot create the secret file {str(path)!r}: {e.strerror or e}",
                              key="--secret-file") from None
    return read_secret(path)


def run_secret(folder: str | Path) -> Secret:
    """A fresh secret for one run, in ``folder`` (a private temporary folder the caller removes)."""
    return ensure_secret(Path(folder) / "secret")
