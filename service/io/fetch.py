"""Fetch an image URL without becoming a proxy into the private network (SSRF).

Each hop: only http/https; resolve the host; refuse non-public addresses unless listed
(``AddressPolicy``, listed ones on the listed ports only); connect to the very address that was
checked (the request URL is rewritten to the IP, the Host header and TLS SNI keep the name, so a
second DNS answer cannot swap the target); follow at most ``max_redirects`` redirects by hand,
checking each; stream the body under a byte cap; accept only image-like content types. The
whole fetch ends at the request's deadline when that comes before ``total_timeout_s``.

Errors name the URL's host as the client wrote it, never an address it resolved to, and quote
what the remote server sent only through ``echo``; the addresses go to the log.

All network access goes through an httpx transport, injectable for tests.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import ssl
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import httpx

from service.errors import (
    DeadlineExceeded,
    FetchError,
    FetchTimeout,
    ForbiddenURL,
    PayloadTooLarge,
    echo,
)
from service.io.addresses import AddressPolicy, IPAddress, parse_ip

log = logging.getLogger("sextant.fetch")

Resolver = Callable[[str], Sequence[str]]

DEFAULT_CONTENT_TYPES = (
    "image/png",
    "image/jpeg",
    "image/jpg",
    "application/octet-stream",
    "application/x-npy",
)
_REDIRECTS = frozenset({301, 302, 303, 307, 308})


def resolve_host(host: str) -> list[str]:
    """All addresses getaddrinfo gives for host, in its order, without repeats (blocking)."""
    infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    return list(dict.fromkeys(str(info[4][0]) for info in infos))


class _ConnectFailed(Exception):
    """No connection to one address; the next one may be tried."""


class _BorrowedTransport(httpx.AsyncBaseTransport):
    """Lends an injected transport to a short-lived client without letting it close it."""

    def __init__(self, inner: httpx.AsyncBaseTransport) -> None:
        self._inner = inner

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        return await self._inner.handle_async_request(request)

    async def aclose(self) -> None:
        return None


class UrlFetcher:
    """Fetches request images by URL under the rules above; one instance serves many requests.

    Args:
        connect_timeout_s: limit for name resolution and for the TCP/TLS connect.
        read_timeout_s: limit between two received chunks.
        total_timeout_s: limit for the whole fetch, all redirects included; default
            max(15 s, connect + read timeout).
        max_bytes: largest body accepted (PayloadTooLarge past it).
        allowed_content_types: media types accepted (parameters such as charset ignored).
        allow_hosts: host names (or "*.suffix") allowed even when they resolve to
            non-public addresses.
        allow_networks: CIDRs whose addresses are allowed even when not public.
        allow_ports: the ports such an allow-listed, non-public address may be fetched on.
        max_redirects: redirects followed before giving up.
        resolver: host -> IP strings; blocking, run in a thread; default getaddrinfo.
        transport: httpx transport for every request (tests pass httpx.MockTransport).
        verify: TLS verification: True (system/certifi CAs), an SSLContext trusting
            your CA, or False (never in production). Certificates are checked against
            the URL's host name, not the IP connected to.
    """

    def __init__(
        self,
        *,
        connect_timeout_s: float = 2.0,
        read_timeout_s: float = 5.0,
        total_timeout_s: float | None = None,
        max_bytes: int = 20 * 1024 * 1024,
        allowed_content_types: Iterable[str] = DEFAULT_CONTENT_TYPES,
        allow_hosts: Iterable[str] = (),
        allow_networks: Iterable[str] = (),
        allow_ports: Iterable[int] = (80, 443),
        max_redirects: int = 3,
        resolver: Resolver | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
        verify: ssl.SSLContext | bool = True,
        user_agent: str = "sextant-fetch/0.1",
    ) -> None:
        if total_timeout_s is None:
            total_timeout_s = max(15.0, connect_timeout_s + read_timeout_s)
        for name, value in (
            ("connect_timeout_s", connect_timeout_s),
            ("read_timeout_s", read_timeout_s),
            ("total_timeout_s", total_timeout_s),
            ("max_bytes", max_bytes),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if max_redirects < 0:
            raise ValueError(f"max_redirects must be >= 0, got {max_redirects!r}")
        self._timeout = httpx.Timeout(
            connect=connect_timeout_s,
            read=read_timeout_s,
            write=read_timeout_s,
            pool=connect_timeout_s,
        )
        self._connect_timeout_s = connect_timeout_s
        self._total_timeout_s = total_timeout_s
        self._max_bytes = max_bytes
        self._content_types = frozenset(t.strip().lower() for t in allowed_content_types)
        self._policy = AddressPolicy.build(
            allow_hosts=allow_hosts, allow_networks=allow_networks, allow_ports=allow_ports
        )
        self._max_redirects = max_redirects
        self._resolver = resolver or resolve_host
        self._transport = transport
        # One context for all hops: building one loads the CA bundle (tens of ms).
        self._ssl_context = (
            verify if isinstance(verify, ssl.SSLContext) else httpx.create_ssl_context(verify)
        )
        self._headers = {
            "User-Agent": user_agent,
            "Accept": ", ".join(sorted(self._content_types)),
            # The bytes as stored: no CPU spent inflating a gzip bomb up to the cap.
            "Accept-Encoding": "identity",
        }

    @classmethod
    def from_settings(
        cls,
        settings: Any,
        *,
        resolver: Resolver | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> UrlFetcher:
        """Build from any object carrying this class's keyword names as attributes."""
        names = (
            "connect_timeout_s",
            "read_timeout_s",
            "total_timeout_s",
            "max_bytes",
            "allowed_content_types",
            "allow_hosts",
            "allow_networks",
            "allow_ports",
            "max_redirects",
        )
        kwargs = {n: getattr(settings, n) for n in names if getattr(settings, n, None) is not None}
        return cls(**kwargs, resolver=resolver, transport=transport)

    async def fetch(self, url: str, *, field: str, deadline: float | None = None) -> bytes:
        """Return the body at url; errors name the request field.

        ``deadline`` (``time.monotonic()``) is the request's: the fetch ends there when that
        comes before ``total_timeout_s``.

        Raises:
            ForbiddenURL: bad scheme, credentials in the URL, refused address or port, a
                redirect to something that is not an http(s) URL, too many redirects.
            FetchTimeout: resolution, connect, a read or the whole fetch took too long.
            DeadlineExceeded: the request's deadline came first.
            PayloadTooLarge: the body is over max_bytes.
            FetchError: anything else (unresolvable host, HTTP error status, wrong content
                type, broken connection).
        """
        limit_s = self._total_timeout_s
        by_deadline = False
        if deadline is not None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DeadlineExceeded(
                    f"{field}: the request's deadline passed before the fetch", field=field
                )
            by_deadline = remaining < limit_s
            limit_s = min(limit_s, remaining)
        try:
            async with asyncio.timeout(limit_s):
                return await self._follow(url, field=field)
        except TimeoutError:
            if by_deadline:
                raise DeadlineExceeded(
                    f"{field}: the request's deadline (timeout_ms) passed while fetching the URL",
                    field=field,
                ) from None
            raise FetchTimeout(
                f"{field}: fetching the URL took longer than {self._total_timeout_s:g} s",
                field=field,
            ) from None

    async def _follow(self, url: str, *, field: str) -> bytes:
        target = _parse_url(url, field=field)
        for _hop in range(self._max_redirects + 1):
            addresses = await self._checked_addresses(target, field=field)
            location = await self._get_from_any(target, addresses, field=field)
            if isinstance(location, bytes):
                return location
            try:
                target = _parse_url(str(target.join(location)), field=field)
            except (httpx.InvalidURL, TypeError, ValueError):
                raise ForbiddenURL(
                    f"{field}: the server redirected to {echo(location)}, not an http(s) URL",
                    field=field,
                ) from None
        raise ForbiddenURL(f"{field}: more than {self._max_redirects} redirects", field=field)

    async def _checked_addresses(self, url: httpx.URL, *, field: str) -> list[IPAddress]:
        """Every address of the URL's host, each allowed by the policy (else ForbiddenURL)."""
        host = url.raw_host.decode("ascii")
        literal = parse_ip(host)
        addresses = [literal] if literal is not None else await self._resolve(host, field=field)
        port = url.port or (443 if url.scheme == "https" else 80)
        for ip in addresses:
            reason = self._policy.refusal(host, ip, port)
            if reason is not None:
                log.info("refused a fetch of %s (%s:%d): %s", host, ip, port, reason)
                raise ForbiddenURL(f"{field}: {reason}", field=field)
        return addresses

    async def _get_from_any(
        self, url: httpx.URL, addresses: list[IPAddress], *, field: str
    ) -> bytes | str:
        # Try the checked addresses in order while connections are refused (a name with
        # IPv6 and IPv4 answers, of which only one listens); time-outs end the fetch.
        for ip in addresses[:-1]:
            try:
                return await self._get(url, ip, field=field)
            except _ConnectFailed:
                continue
        try:
            return await self._get(url, addresses[-1], field=field)
        except _ConnectFailed as exc:
            log.info("no connection to %s (%s): %s", url.host, addresses, exc.__cause__)
            raise FetchError(f"{field}: could not connect to {url.host}", field=field) from None

    async def _resolve(self, host: str, *, field: str) -> list[IPAddress]:
        try:
            async with asyncio.timeout(self._connect_timeout_s):
                answers = await asyncio.to_thread(self._resolver, host)
        except TimeoutError:
            raise FetchTimeout(f"{field}: resolving {host} timed out", field=field) from None
        except (OSError, UnicodeError, ValueError) as exc:
            log.info("could not resolve %s: %s", host, exc)
            raise FetchError(f"{field}: could not resolve {host}", field=field) from None
        addresses = [parse_ip(str(a)) for a in answers]
        if not addresses:
            raise FetchError(f"{field}: {host} has no addresses", field=field)
        if any(a is None for a in addresses):
            raise ForbiddenURL(f"{field}: {host} resolved to an unparseable address", field=field)
        return [a for a in addresses if a is not None]

    async def _get(self, url: httpx.URL, ip: IPAddress, *, field: str) -> bytes | str:
        """GET url from ip: the body, or the Location of a redirect."""
        host = url.raw_host.decode("ascii")
        headers = {**self._headers, "Host": url.netloc.decode("ascii")}
        # A fresh pool per hop: a pooled connection is keyed by IP alone and would carry
        # another host's TLS session.
        transport = (
            _BorrowedTransport(self._transport)
            if self._transport is not None
            else httpx.AsyncHTTPTransport(verify=self._ssl_context, retries=0, trust_env=False)
        )
        try:
            async with httpx.AsyncClient(
                transport=transport, timeout=self._timeout, follow_redirects=False, trust_env=False
            ) as client:
                request = client.build_request(
                    "GET",
                    url.copy_with(host=str(ip)),
                    headers=headers,
                    extensions={"sni_hostname": host},
                )
                response = await client.send(request, stream=True)
                try:
                    return await self._read(response, field=field)
                finally:
                    await response.aclose()
        except httpx.ConnectError as exc:
            raise _ConnectFailed() from exc
        except httpx.TimeoutException as exc:
            raise FetchTimeout(
                f"{field}: {host} timed out ({type(exc).__name__})", field=field
            ) from None
        except httpx.InvalidURL:
            # httpx parses a redirect's Location itself (for ``next_request``) and refuses
            # what is not a URL it can follow: data:, javascript:, mailto:, ...
            raise ForbiddenURL(
                f"{field}: {host} redirected to something that is not an http(s) URL",
                field=field,
            ) from None
        except httpx.HTTPError as exc:
            # the message can carry the address connected to: logged, not returned
            log.info("fetching from %s (%s) failed: %s", host, ip, exc)
            raise FetchError(
                f"{field}: fetching from {host} failed ({type(exc).__name__})", field=field
            ) from None

    async def _read(self, response: httpx.Response, *, field: str) -> bytes | str:
        status = response.status_code
        if status in _REDIRECTS:
            location = response.headers.get("Location")
            if not location:
                raise FetchError(f"{field}: HTTP {status} redirect without Location", field=field)
            return location
        if not 200 <= status < 300:
            raise FetchError(f"{field}: the server answered HTTP {status}", field=field)
        media_type = response.headers.get("Content-Type", "").split(";")[0].strip().lower()
        if media_type not in self._content_types:
            raise FetchError(
                f"{field}: content type {echo(media_type or '(none)')} is not one of "
                f"{sorted(self._content_types)}",
                field=field,
            )
        declared = response.headers.get("Content-Length", "")
        if declared.isdigit() and int(declared) > self._max_bytes:
            raise self._too_large(field, f"declares {declared} bytes")
        body = bytearray()
        async for chunk in response.aiter_bytes():
            body += chunk
            if len(body) > self._max_bytes:
                raise self._too_large(field, "sent more")
        return bytes(body)

    def _too_large(self, field: str, what: str) -> PayloadTooLarge:
        return PayloadTooLarge(
            f"{field}: the response {what}; the limit is {self._max_bytes} bytes", field=field
        )


def _parse_url(url: str, *, field: str) -> httpx.URL:
    try:
        parsed = httpx.URL(url)
    except (httpx.InvalidURL, TypeError, ValueError) as exc:
        raise ForbiddenURL(f"{field}: not a valid URL: {echo(str(exc))}", field=field) from None
    if parsed.scheme not in ("http", "https"):
        raise ForbiddenURL(
            f"{field}: scheme {echo(parsed.scheme)} is not allowed (http or https only)",
            field=field,
        )
    if not parsed.host:
        raise ForbiddenURL(f"{field}: the URL has no host", field=field)
    if parsed.userinfo:
        raise ForbiddenURL(f"{field}: credentials in the URL are not allowed", field=field)
    return parsed
