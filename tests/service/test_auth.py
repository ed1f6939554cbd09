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
    site = keys.reader("site")
    assert site("site-1") and not site("office")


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


def test_a_key_file_without_keys_is_an_error_not_auth_off(tmp_path) -> None:
    path = tmp_path / "keys"
    path.write_text("# ops admin\n\n   \n# nothing yet\n")
    with pytest.raises(InvalidInput, match="holds no API key") as info:
        ApiKeys.load([], path)
    assert str(path) in info.value.message
    with pytest.raises(InvalidInput, match="holds no API key"):
        ApiKeys.load(["inline admin"], path)  # inline keys do not excuse an empty file


def test_auth_required_and_off(tmp_path) -> None:
    with pytest.raises(InvalidInput, match="PLACEREC_AUTH=off"):
        ApiKeys.load([], None, auth="required")
    assert ApiKeys.load(["k admin"], None, auth="required").enabled
    assert not ApiKeys.load([], None, auth="off").enabled
    with pytest.raises(InvalidInput, match="PLACEREC_AUTH=off but API keys"):
        ApiKeys.load(["k admin"], None, auth="off")
