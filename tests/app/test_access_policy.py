"""Tests for app/core/access.py (which Host headers and Origins a port answers) and the
settings that configure it (MANDIBLE_ALLOWED_HOSTS, MANDIBLE_ALLOWED_ORIGINS,
MANDIBLE_CONSOLE_TOKEN[_FILE])."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from app.core.access import AccessConfigError, HostPolicy, origin_key, split_host
from app.core.config import Settings, resolve_console_token


@pytest.mark.parametrize(("value", "want"), [
    ("127.0.0.1:8080", ("127.0.0.1", 8080)), ("LocalHost", ("localhost", None)),
    ("[::1]:80", ("[::1]", 80)), ("or-pc.local:9000", ("or-pc.local", 9000))])
def test_split_host(value: str, want: tuple[str, int | None]) -> None:
    assert split_host(value) == want


@pytest.mark.parametrize("value", ["", "a b", "[::1", "x:", "x:0", "x:65536", "x:1:2",
                                   "-x", "x_y", "ex ample.com", "[::1]x", "a@b"])
def test_split_host_refuses(value: str) -> None:
    with pytest.raises(ValueError):
        split_host(value)


def test_origin_keys_fill_in_the_default_port_and_refuse_the_rest() -> None:
    assert origin_key("http://LOCALHOST") == ("http", "localhost", 80)
    assert origin_key("https://a.b:8443/") == ("https", "a.b", 8443)
    for bad in ("null", "*", "file://", "http://a/b", "http://u@a", "ftp://a", "http://a:x",
                "http://a?q", "", "http://[::1"):
        assert origin_key(bad) is None, bad


def test_host_policy_loopback_with_the_port_only() -> None:
    p = HostPolicy.build("127.0.0.1")
    for ok in ("127.0.0.1:8000", "localhost:8000", "[::1]:8000", "LOCALHOST:8000"):
        assert p.host_allowed(ok, 8000), ok
    for bad in ("evil.example", "evil.example:8000", "127.0.0.1", "127.0.0.1:8001", "",
                None, "localhost.:8000", "127.0.0.2:8000", "127.0.0.1:8000:1"):
        assert not p.host_allowed(bad, 8000), bad
    assert p.host_allowed("localhost", 80)  # a browser leaves out only the default port


def test_host_policy_configured_names_and_bind_address() -> None:
    p = HostPolicy.build("10.0.0.5", hosts=("or-pc.local", "gw.local:9000"),
                         origins=("https://portal.local",))
    assert p.host_allowed("10.0.0.5:8000", 8000)
    assert p.host_allowed("or-pc.local:8000", 8000)
    assert p.host_allowed("gw.local:9000", 8000) and not p.host_allowed("gw.local:8000", 8000)
    assert HostPolicy.build("0.0.0.0").names == HostPolicy.build("127.0.0.1").names
    assert "[fe80::1]" in HostPolicy.build("fe80::1").names
    assert p.origin_allowed("http://or-pc.local:8000", 8000)
    assert p.origin_allowed("https://portal.local:443", 8000)
    assert p.origin_allowed("http://gw.local:9000", 8000)
    assert not p.origin_allowed("http://or-pc.local:8001", 8000)
    assert not p.origin_allowed("http://evil.example:8000", 8000)
    assert p.origin_allowed("http://x.local:1", 8000, also={("http", "x.local", 1)})


@pytest.mark.parametrize(("hosts", "origins"), [(("bad host",), ()), ((), ("null",)),
                                                ((), ("http://a/path",))])
def test_host_policy_refuses_malformed_configuration(hosts: tuple[str, ...],
                                                     origins: tuple[str, ...]) -> None:
    with pytest.raises(AccessConfigError):
        HostPolicy.build("127.0.0.1", hosts, origins)


def test_settings_read_comma_separated_lists_from_the_environment(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MANDIBLE_ALLOWED_HOSTS", "or-pc.local, gw.local:9000,")
    monkeypatch.setenv("MANDIBLE_ALLOWED_ORIGINS", "https://portal.local")
    s = Settings()
    assert s.allowed_hosts == ("or-pc.local", "gw.local:9000")
    assert s.allowed_origins == ("https://portal.local",)
    monkeypatch.setenv("MANDIBLE_ALLOWED_ORIGINS", "ftp://x")
    with pytest.raises(ValidationError, match="allowed origin 'ftp://x'"):
        Settings()


def test_console_token_order_env_file_generated_or_named_only(tmp_path: Path) -> None:
    f = tmp_path / "console.token"
    f.write_text("from-the-file-0123456789\nignored\n")
    assert resolve_console_token(Settings(console_token="from-the-flag-0123456789",
                                          console_token_file=f), False) == (
        "from-the-flag-0123456789", False)
    assert resolve_console_token(Settings(console_token_file=f), True) == (
        "from-the-file-0123456789", False)
    token, generated = resolve_console_token(Settings(), False)
    assert generated and token is not None and len(token) >= 32
    assert resolve_console_token(Settings(), True) == (None, False)  # named operators only
    with pytest.raises(ValidationError, match="at least 16"):
        Settings(console_token="short")
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError, match="is empty"):
        resolve_console_token(Settings(console_token_file=tmp_path / "empty"), False)
    with pytest.raises(ValueError, match="cannot read"):
        resolve_console_token(Settings(console_token_file=tmp_path / "missing"), False)
