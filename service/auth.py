"""Optional API keys with per-map read/write scopes.

A key line is ``KEY SCOPE [SCOPE...]`` (from `Settings.api_keys` or the `api_key_file`; blank lines and
``#`` comments are skipped). A scope is ``read:MAP``, ``write:MAP`` or ``admin``; MAP may be ``*``
(every map) or end in ``*`` (a prefix, e.g. ``write:site-*``). ``write`` implies ``read`` on the same
maps; ``admin`` implies both on every map.

Fail closed: a key file that holds no key (only comments or blank lines) is a startup error, not
"authentication off". `Settings.auth` says what no keys at all means: ``auto`` (the default for a
local ``placerec serve``) serves without authentication, ``required`` (the Docker image) refuses to
start, ``off`` serves without authentication and refuses keys given beside it.

Transports pass the raw key (REST: ``Authorization: Bearer KEY``; gRPC: ``authorization`` metadata)
to `ApiKeys.authorize`, which raises `Unauthenticated` / `PermissionDenied`.
"""

from __future__ import annotations

import hmac
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from service.errors import InvalidInput, PermissionDenied, Unauthenticated

if TYPE_CHECKING:
    from service.settings import Settings

Access = Literal["read", "write"]


@dataclass(frozen=True)
class Scope:
    """One grant: `access` ("read" | "write" | "admin") on maps matching `pattern`."""

    access: str
    pattern: str

    def covers(self, map_id: str | None, access: Access) -> bool:
        """Whether this grant allows `access` on `map_id` (None: an operation on no one map)."""
        if self.access == "admin":
            return True
        if access == "write" and self.access != "write":
            return False
        if map_id is None:
            return self.pattern == "*"
        if self.pattern.endswith("*"):
            return map_id.startswith(self.pattern[:-1])
        return map_id == self.pattern


def parse_scope(text: str) -> Scope:
    """``read:office`` -> Scope("read", "office"); ``admin`` -> Scope("admin", "*")."""
    if text == "admin":
        return Scope("admin", "*")
    access, sep, pattern = text.partition(":")
    if not sep or access not in ("read", "write") or not pattern:
        raise InvalidInput(f"api key scope {text!r} must be read:MAP, write:MAP or admin", "api_keys")
    return Scope(access, pattern)


@dataclass(frozen=True)
class ApiKeys:
    """The configured keys and their scopes; empty means authentication is off."""

    keys: tuple[tuple[str, tuple[Scope, ...]], ...] = ()

    @property
    def enabled(self) -> bool:
        """True when at least one key is configured."""
        return bool(self.keys)

    @classmethod
    def from_lines(cls, lines: list[str]) -> ApiKeys:
        """Parse key lines (see the module docstring); raises InvalidInput for a malformed line."""
        keys = []
        for raw in lines:
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            key, *scopes = line.split()
            if not scopes:
                raise InvalidInput("every api key line needs at least one scope after the key", "api_keys")
            keys.append((key, tuple(parse_scope(s) for s in scopes)))
        return cls(tuple(keys))

    @classmethod
    def load(cls, inline: list[str], path: Path | None, auth: str = "auto") -> ApiKeys:
        """Keys from settings (`inline`) plus those of the file at `path` (if given), checked against
        the `auth` mode (see the module docstring); InvalidInput says what is wrong."""
        keys = cls.from_lines(list(inline))
        if path is not None:
            try:
                text = Path(path).read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as exc:
                raise InvalidInput(f"cannot read the API key file {path}: {exc}", "api_key_file") from exc
            from_file = cls.from_lines(text.splitlines())
            if not from_file.enabled:
                raise InvalidInput(
                    f"the API key file {path} holds no API key (only comments or blank lines); add "
                    "`KEY SCOPE...` lines, or set PLACEREC_AUTH=off and no key file to serve without keys",
                    "api_key_file",
                )
            keys = cls(keys.keys + from_file.keys)
        if auth == "required" and not keys.enabled:
            raise InvalidInput(
                "authentication is required (PLACEREC_AUTH=required) but no API key is configured: set "
                "PLACEREC_API_KEY_FILE (or PLACEREC_API_KEYS), or PLACEREC_AUTH=off to serve without keys",
                "api_key_file",
            )
        if auth == "off" and keys.enabled:
            raise InvalidInput(
                "PLACEREC_AUTH=off but API keys are configured; remove them or drop PLACEREC_AUTH=off",
                "api_key_file",
            )
        return keys

    @classmethod
    def of_settings(cls, settings: Settings) -> ApiKeys:
        """The keys `settings` configure (see `load`)."""
        return cls.load(settings.api_keys, settings.api_key_file, settings.auth)

    def scopes_of(self, key: str | None) -> tuple[Scope, ...]:
        """The scopes of `key`; raises Unauthenticated when keys are on and `key` is missing or unknown."""
        if not self.enabled:
            return (Scope("admin", "*"),)
        if not key:
            raise Unauthenticated("an API key is required (Authorization: Bearer KEY)", "authorization")
        found: tuple[Scope, ...] | None = None
        # Compare against every key in constant time, so timing does not reveal a key's prefix.
        for known, scopes in self.keys:
            if hmac.compare_digest(known.encode(), key.encode()):
                found = scopes
        if found is None:
            raise Unauthenticated("unknown API key", "authorization")
        return found

    def authorize(self, key: str | None, map_id: str | None, access: Access) -> None:
        """Raise unless `key` may `access` map `map_id` (None: every map, e.g. to create one)."""
        scopes = self.scopes_of(key)
        if not any(s.covers(map_id, access) for s in scopes):
            target = f"map {map_id!r}" if map_id is not None else "all maps"
            raise PermissionDenied(f"this API key may not {access} {target}", "authorization")

    def reader(self, key: str | None, *, strict: bool = True) -> Callable[[str], bool]:
        """Which maps `key` may see: the one filter of every listing (REST /v1/maps, gRPC ListMaps,
        /readyz, /metrics). `strict`: a missing or unknown key raises Unauthenticated (listing maps);
        otherwise it sees none (probes need no key)."""
        try:
            scopes = self.scopes_of(key)
        except Unauthenticated:
            if strict:
                raise
            return lambda _map_id: False
        return lambda map_id: any(s.covers(map_id, "read") for s in scopes)
