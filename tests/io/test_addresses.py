from __future__ import annotations

import pytest

from service.io.addresses import AddressPolicy, non_public_reason, parse_ip


@pytest.mark.parametrize(
    ("address", "reason"),
    [
        ("8.8.8.8", None),
        ("2606:4700::1111", None),
        ("::ffff:8.8.8.8", None),
        ("127.0.0.1", "loopback"),
        ("127.255.0.9", "loopback"),
        ("::1", "loopback"),
        ("10.1.2.3", "private"),
        ("172.16.0.1", "private"),
        ("192.168.1.1", "private"),
        ("fc00::1", "private"),
        ("169.254.169.254", "cloud metadata"),
        ("169.254.1.1", "link-local"),
        ("fe80::1", "link-local"),
        ("224.0.0.1", "multicast"),
        ("ff02::1", "multicast"),
        ("0.0.0.0", "unspecified"),
        ("::", "unspecified"),
        ("100.64.0.1", "not globally routable"),
        ("::ffff:127.0.0.1", "loopback"),
        ("::ffff:169.254.169.254", "metadata"),
        ("64:ff9b::a00:1", "private"),
        ("2002:7f00:1::", "loopback"),
    ],
)
def test_non_public_reason(address: str, reason: str | None) -> None:
    ip = parse_ip(address)
    assert ip is not None
    got = non_public_reason(ip)
    if reason is None:
        assert got is None
    else:
        assert got is not None and reason in got


def test_parse_ip_takes_only_canonical_literals() -> None:
    assert parse_ip("[::1]") == parse_ip("::1")
    assert parse_ip("images.example.com") is None
    assert parse_ip("2130706433") is None  # resolved by the resolver, then checked


def test_policy_allow_lists() -> None:
    policy = AddressPolicy.build(
        allow_hosts=["Cam.Lab.", "*.models.internal"], allow_networks=["10.20.0.0/16", "fd00::/8"]
    )
    private, other = parse_ip("10.20.3.4"), parse_ip("10.21.0.1")
    assert private is not None and other is not None
    assert policy.refusal("anything", private) is None
    assert policy.refusal("anything", other) is not None
    assert policy.refusal("cam.lab", other) is None
    assert policy.refusal("a.b.models.internal", other) is None
    assert policy.refusal("models.internal.evil.com", other) is not None
    for address in ("fd12::1", "8.8.8.8"):
        ip = parse_ip(address)
        assert ip is not None and policy.refusal("x", ip) is None


def test_malformed_network() -> None:
    with pytest.raises(ValueError, match="not a CIDR"):
        AddressPolicy.build(allow_networks=["10.0.0.0/40"])
