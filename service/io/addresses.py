"""Which addresses a URL fetch may connect to: public ones, plus an explicit allow-list.

Pure: host names, IP addresses and ports in, a refusal reason (or None) out. The fetcher
resolves names and asks here about every address it got, on every redirect hop. A refusal
never says what a name resolved to (that would map the private network for the client); the
fetcher logs it instead.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable
from dataclasses import dataclass

IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address
IPNetwork = ipaddress.IPv4Network | ipaddress.IPv6Network

_NAT64 = ipaddress.ip_network("64:ff9b::/96")
_CLOUD_METADATA = ipaddress.ip_address("169.254.169.254")


def parse_ip(text: str) -> IPAddress | None:
    """The address written in text (canonical forms only), or None for a host name."""
    try:
        return ipaddress.ip_address(text.strip("[]"))
    except ValueError:
        return None


def _embedded_ipv4(ip: IPAddress) -> ipaddress.IPv4Address | None:
    # An IPv6 address that carries an IPv4 one reaches that IPv4 host: judge that one.
    if isinstance(ip, ipaddress.IPv4Address):
        return None
    if ip.ipv4_mapped is not None:
        return ip.ipv4_mapped
    if ip in _NAT64:
        return ipaddress.IPv4Address(int(ip) & 0xFFFFFFFF)
    return ip.sixtofour


def non_public_reason(ip: IPAddress) -> str | None:
    """Why ip is not a public unicast address ("loopback", "private", ...), or None."""
    inner = _embedded_ipv4(ip)
    if inner is not None:
        reason = non_public_reason(inner)
        if reason:
            return f"{reason} (embedded in {ip})"
        if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
            return None  # exactly that public IPv4 host
    if ip.is_unspecified:
        return "unspecified"
    if ip.is_loopback:
        return "loopback"
    if ip == _CLOUD_METADATA:
        return "link-local (cloud metadata service)"
    if ip.is_link_local:
        return "link-local"
    if ip.is_multicast:
        return "multicast"
    if ip.is_private:
        return "private"
    if ip.is_reserved:
        return "reserved"
    if not ip.is_global:
        return "not globally routable"
    return None


@dataclass(frozen=True)
class AddressPolicy:
    """Public addresses are allowed; others only when their host or network is listed.

    allow_hosts: lower-case host names (or IP literals); "*.example.com" matches subdomains.
    allow_networks: networks whose addresses are allowed even when not public.
    allow_ports: the ports a non-public address allowed by either list may be fetched on.
    """

    allow_hosts: frozenset[str] = frozenset()
    allow_networks: tuple[IPNetwork, ...] = ()
    allow_ports: frozenset[int] = frozenset({80, 443})

    @classmethod
    def build(
        cls,
        *,
        allow_hosts: Iterable[str] = (),
        allow_networks: Iterable[str] = (),
        allow_ports: Iterable[int] = (80, 443),
    ) -> AddressPolicy:
        """Build from settings strings; raise ValueError naming a malformed CIDR or port."""
        networks = []
        for cidr in allow_networks:
            try:
                networks.append(ipaddress.ip_network(cidr, strict=False))
            except ValueError as exc:
                raise ValueError(f"allow_networks: {cidr!r} is not a CIDR: {exc}") from None
        ports = frozenset(allow_ports)
        bad = sorted(p for p in ports if not 1 <= p <= 65535)
        if bad:
            raise ValueError(f"allow_ports: {bad} are not TCP ports (1..65535)")
        hosts = frozenset(h.strip().lower().rstrip(".") for h in allow_hosts if h.strip())
        return cls(allow_hosts=hosts, allow_networks=tuple(networks), allow_ports=ports)

    def host_allowed(self, host: str) -> bool:
        name = host.lower().rstrip(".")
        if name in self.allow_hosts:
            return True
        return any(
            pattern.startswith("*.") and name.endswith(pattern[1:]) for pattern in self.allow_hosts
        )

    def refusal(self, host: str, ip: IPAddress, port: int | None = None) -> str | None:
        """Why connecting to ip:port (resolved from host) is refused, or None when allowed.

        The reason names the host as the client wrote it, and the kind of address only when
        the client wrote the address itself.
        """
        reason = non_public_reason(ip)
        if reason is None:
            return None
        listed = self.host_allowed(host) or any(
            ip.version == net.version and ip in net for net in self.allow_networks
        )
        if not listed:
            if parse_ip(host) is not None:
                return f"{host} is not a public address ({reason})"
            return f"{host} is not a public address"
        if port is not None and port not in self.allow_ports:
            return f"port {port} is not one of the ports allowed for {host}"
        return None
