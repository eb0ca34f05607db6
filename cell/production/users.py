"""Who may watch and who may command the cell: a users file of names, roles and password
hashes, shared by the OPC UA server and the operator's page.

The file (YAML)::

    users:
      alice: {role: operator, password: "scrypt$16384$8$1$<salt hex>$<key hex>"}
      bob:   {role: viewer,   password: "scrypt$..."}

Roles: ``viewer`` reads everything and commands nothing; ``operator`` also commands. Hashes
are scrypt (RFC 7914, ``hashlib.scrypt``: memory-hard, in the standard library's OpenSSL
binding, so no extra dependency), 16-byte random salt, compared in constant time.
``cell users add`` writes entries; the file never holds a password.
"""

from __future__ import annotations

import hashlib
import hmac
import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from cell.errors import CellError

ROLES = ("viewer", "operator")
_N, _R, _P = 2**14, 8, 1


class UsersError(CellError):
    """A users file that cannot be used (names the file and the entry)."""


def hash_password(password: str, salt: bytes | None = None) -> str:
    """The stored form of ``password``: ``scrypt$N$r$p$salt$key`` (hex)."""
    if not password:
        raise UsersError("an empty password is not a password")
    salt = salt if salt is not None else os.urandom(16)
    key = hashlib.scrypt(password.encode(), salt=salt, n=_N, r=_R, p=_P, dklen=32)
    return f"scrypt${_N}${_R}${_P}${salt.hex()}${key.hex()}"


def verify_password(password: str, stored: str) -> bool:
    """True when ``password`` matches the stored hash (constant-time comparison)."""
    try:
        scheme, n, r, p, salt, key = stored.split("$")
        if scheme != "scrypt":
            return False
        got = hashlib.scrypt(password.encode(), salt=bytes.fromhex(salt), n=int(n), r=int(r),
                             p=int(p), dklen=len(key) // 2)  # fmt: skip
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got.hex(), key)


@dataclass(frozen=True)
class User:
    name: str
    role: str

    @property
    def may_command(self) -> bool:
        return self.role == "operator"


class Users:
    """The users of one file; :meth:`authenticate` is the only way to get one."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._entries = _read(self.path)

    def authenticate(self, name: str | None, password: str | None) -> User | None:
        entry = self._entries.get(name or "")
        if entry is None or not password or not verify_password(password, entry["password"]):
            return None
        return User(name or "", entry["role"])

    def role_of(self, name: str) -> str | None:
        entry = self._entries.get(name)
        return None if entry is None else entry["role"]

    def names(self) -> list[str]:
        return sorted(self._entries)


def _read(path: Path) -> dict[str, dict[str, str]]:
    try:
        data = yaml.safe_load(path.read_text()) if path.exists() else None
    except (OSError, yaml.YAMLError) as exc:
        raise UsersError(f"{path}: not a readable users file ({exc})") from exc
    if data is None:
        raise UsersError(f"{path}: no users file (write one with `cell users add`)")
    users = data.get("users") if isinstance(data, dict) else None
    if not isinstance(users, dict) or not users:
        raise UsersError(f"{path}: expected `users:` mapping names to role and password")
    for name, entry in users.items():
        where = f"{path}: users.{name}"
        if not isinstance(entry, dict) or set(entry) != {"role", "password"}:
            raise UsersError(f"{where}: expected exactly `role` and `password`")
        if entry["role"] not in ROLES:
            raise UsersError(f"{where}.role: {entry['role']!r} is not one of {', '.join(ROLES)}")
        if not str(entry["password"]).startswith("scrypt$"):
            raise UsersError(f"{where}.password: not a scrypt hash (never a plain password)")
    return {str(k): {"role": v["role"], "password": str(v["password"])} for k, v in users.items()}


def add_user(path: str | Path, name: str, role: str, password: str) -> None:
    """Add or replace ``name`` in the users file (created if missing; written atomically)."""
    path = Path(path)
    if role not in ROLES:
        raise UsersError(f"role {role!r} is not one of {', '.join(ROLES)}")
    if not name or any(c.isspace() for c in name):
        raise UsersError(f"user name {name!r} must be one word")
    users = _read(path) if path.exists() else {}
    users[name] = {"role": role, "password": hash_password(password)}
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(yaml.safe_dump({"users": users}, sort_keys=True))
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)
