"""API keys and scopes: parsing, constant-time lookup, per-map read/write, prefixes, admin."""

from __future__ import annotations

import pytest

from service.auth import ApiKeys
from service.errors import InvalidInput, PermissionDenied, Unauthenticated


def test_no_keys_means_no_authentication() -> None:
    keys = ApiKeys.load([], None)
    assert not keys.enabled
    keys.authorize(None, "office", "write")


def test_scopes_grant_what_they_say(tmp_path) -> None:
    path = tmp_path / "keys"
    path.write_text("ops admin  # full access\n\nsite write:site-* read:shared\n")
    keys = ApiKeys.load(["viewer read:*"], path)
    keys.authorize("viewer", "anything", "read")
    with pytest.raises(PermissionDenied):
        keys.authorize("viewer", "anything", "write")
    keys.authorize("site", "site-7", "write")
    keys.authorize("site", "site-7", "read")  # write implies read
    keys.authorize("site", "shared", "read")
    with pytest.raises(PermissionDenied):
        keys.authorize("site", "shared", "write")
    with pytest.raises(PermissionDenied):
        keys.authorize("site", None, "read")  # "every map" needs a * scope
    keys.authorize("ops", None, "write")
    assert keys.may("site", "site-1", "read") and not keys.may("site", "office", "read")


def test_missing_or_unknown_keys_are_unauthenticated() -> None:
    keys = ApiKeys.from_lines(["k read:*"])
    with pytest.raises(Unauthenticated):
        keys.authorize(None, "office", "read")
    with pytest.raises(Unauthenticated):
        keys.authorize("k2", "office", "read")


@pytest.mark.parametrize("line", ["lonely-key", "k read", "k delete:x", "k read:"])
def test_malformed_lines_are_refused(line: str) -> None:
    with pytest.raises(InvalidInput):
        ApiKeys.from_lines([line])
