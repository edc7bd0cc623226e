"""UrlFetcher against httpx.MockTransport (rules, rebinding) and a real 127.0.0.1 server."""

from __future__ import annotations

import asyncio
import shutil
import socket
import ssl
import subprocess
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import httpx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.errors import (
    DeadlineExceeded,
    FetchError,
    FetchTimeout,
    ForbiddenURL,
    PayloadTooLarge,
    SextantError,
)
from service.io.fetch import UrlFetcher

PNG = b"\x89PNG\r\n\x1a\n" + b"\x00" * 200  # the fetcher does not decode: any bytes do
PUBLIC_IP = "93.184.215.14"


def _resolver(table: dict[str, Sequence[str]], calls: list[str] | None = None) -> Callable:
    def resolve(host: str) -> Sequence[str]:
        if calls is not None:
            calls.append(host)
        if host not in table:
            raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")
        return table[host]

    return resolve


def _mock_fetcher(
    handler: Callable[[httpx.Request], httpx.Response], table: dict | None = None, **kwargs
) -> tuple[UrlFetcher, list[httpx.Request]]:
    seen: list[httpx.Request] = []

    async def record(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return handler(request)

    resolver = _resolver(table or {"images.example.com": [PUBLIC_IP]})
    fetcher = UrlFetcher(resolver=resolver, transport=httpx.MockTransport(record), **kwargs)
    return fetcher, seen


def _png_response(request: httpx.Request) -> httpx.Response:
    return httpx.Response(200, headers={"Content-Type": "image/png"}, content=PNG)


# --- rules, through a mock transport ----------------------------------------------------


async def test_connects_to_the_checked_ip_with_host_and_sni_of_the_name() -> None:
    fetcher, seen = _mock_fetcher(_png_response)
    body = await fetcher.fetch("https://images.example.com/a/b.png?x=1", field="rgb_url")
    assert body == PNG
    (request,) = seen
    assert request.url.host == PUBLIC_IP
    assert request.url.path == "/a/b.png" and request.url.query == b"x=1"
    assert request.headers["Host"] == "images.example.com"
    assert request.extensions["sni_hostname"] == "images.example.com"
    assert request.headers["Accept-Encoding"] == "identity"


async def test_explicit_port_is_kept_in_url_and_host_header() -> None:
    fetcher, seen = _mock_fetcher(_png_response)
    await fetcher.fetch("http://images.example.com:8081/x.png", field="rgb_url")
    assert seen[0].url.port == 8081
    assert seen[0].headers["Host"] == "images.example.com:8081"


@pytest.mark.parametrize(
    "url",
    [
        "file:///etc/passwd",
        "ftp://images.example.com/x.png",
        "gopher://images.example.com/",
        "not a url",
        "http:///no-host",
        "http://user:secret@images.example.com/x.png",
    ],
)
async def test_bad_urls_are_forbidden(url: str) -> None:
    fetcher, seen = _mock_fetcher(_png_response)
    with pytest.raises(ForbiddenURL) as info:
        await fetcher.fetch(url, field="rgb_url")
    assert info.value.field == "rgb_url"
    assert seen == []


@pytest.mark.parametrize(
    ("url", "reason"),
    [
        ("http://127.0.0.1/x.png", "loopback"),
        ("http://[::1]/x.png", "loopback"),
        ("http://[::ffff:127.0.0.1]/x.png", "loopback"),
        ("http://10.0.0.7/x.png", "private"),
        ("http://192.168.1.1/x.png", "private"),
        ("http://169.254.169.254/latest/meta-data/", "metadata"),
        ("http://[fe80::1]/x.png", "link-local"),
        ("http://224.0.0.1/x.png", "multicast"),
        ("http://0.0.0.0/x.png", "unspecified"),
        ("http://100.64.0.1/x.png", "not globally routable"),
    ],
)
async def test_non_public_ip_literals_are_forbidden(url: str, reason: str) -> None:
    fetcher, seen = _mock_fetcher(_png_response)
    with pytest.raises(ForbiddenURL, match=reason):
        await fetcher.fetch(url, field="rgb_url")
    assert seen == []


async def test_obfuscated_loopback_is_caught_after_resolution() -> None:
    # "2130706433" is 127.0.0.1 to getaddrinfo; the real resolver answers it offline.
    fetcher = UrlFetcher(transport=httpx.MockTransport(_png_response))
    with pytest.raises(ForbiddenURL, match="2130706433 is not a public address"):
        await fetcher.fetch("http://2130706433/x.png", field="rgb_url")


async def test_a_name_with_any_private_address_is_forbidden() -> None:
    table = {"images.example.com": [PUBLIC_IP, "10.1.2.3"]}
    fetcher, seen = _mock_fetcher(_png_response, table)
    with pytest.raises(ForbiddenURL, match="images.example.com is not a public address") as info:
        await fetcher.fetch("http://images.example.com/x.png", field="rgb_url")
    assert seen == []
    # what the name resolved to stays in the log: the client learns nothing of the network
    assert "10.1.2.3" not in info.value.detail and "private" not in info.value.detail


async def test_allow_lists_admit_private_addresses() -> None:
    table = {"models.internal": ["10.1.2.3"], "cam.lab.internal": ["192.168.5.5"]}
    by_host, _ = _mock_fetcher(_png_response, table, allow_hosts=["*.lab.internal"])
    assert await by_host.fetch("http://cam.lab.internal/x.png", field="f") == PNG
    with pytest.raises(ForbiddenURL):
        await by_host.fetch("http://models.internal/x.png", field="f")
    by_net, _ = _mock_fetcher(_png_response, table, allow_networks=["10.0.0.0/8"])
    assert await by_net.fetch("http://models.internal/x.png", field="f") == PNG


def test_malformed_allow_network_is_a_config_error() -> None:
    with pytest.raises(ValueError, match="allow_networks"):
        UrlFetcher(allow_networks=["10.0.0.0/33"])


def _redirecting(location_for: dict[str, str]) -> Callable[[httpx.Request], httpx.Response]:
    def handler(request: httpx.Request) -> httpx.Response:
        location = location_for.get(request.url.path)
        if location is None:
            return _png_response(request)
        return httpx.Response(302, headers={"Location": location})

    return handler


async def test_redirect_to_the_metadata_service_is_refused() -> None:
    handler = _redirecting({"/x.png": "http://169.254.169.254/latest/meta-data/"})
    fetcher, seen = _mock_fetcher(handler)
    with pytest.raises(ForbiddenURL, match="metadata"):
        await fetcher.fetch("http://images.example.com/x.png", field="rgb_url")
    assert [r.url.host for r in seen] == [PUBLIC_IP]


async def test_redirect_to_a_name_resolving_private_is_refused() -> None:
    table = {"images.example.com": [PUBLIC_IP], "intranet.corp": ["172.16.0.9"]}
    fetcher, seen = _mock_fetcher(_redirecting({"/x.png": "http://intranet.corp/"}), table)
    with pytest.raises(ForbiddenURL, match="intranet.corp is not a public address") as info:
        await fetcher.fetch("http://images.example.com/x.png", field="rgb_url")
    assert len(seen) == 1 and "172.16" not in info.value.detail


async def test_every_hop_is_resolved_again() -> None:
    calls: list[str] = []
    handler = _redirecting({"/a": "/b", "/b": "http://cdn.example.net/c"})
    seen: list[httpx.Request] = []

    def record(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return handler(request)

    table = {"images.example.com": [PUBLIC_IP], "cdn.example.net": ["151.101.1.1"]}
    fetcher = UrlFetcher(resolver=_resolver(table, calls), transport=httpx.MockTransport(record))
    assert await fetcher.fetch("http://images.example.com/a", field="f") == PNG
    assert calls == ["images.example.com", "images.example.com", "cdn.example.net"]
    assert [r.url.path for r in seen] == ["/a", "/b", "/c"]
    assert seen[-1].headers["Host"] == "cdn.example.net"


@pytest.mark.parametrize(("hops", "ok"), [(3, True), (4, False)])
async def test_at_most_three_redirects(hops: int, ok: bool) -> None:
    chain = {f"/{i}": f"/{i - 1}" for i in range(1, hops + 1)}
    fetcher, _ = _mock_fetcher(_redirecting(chain))
    if ok:
        assert await fetcher.fetch(f"http://images.example.com/{hops}", field="f") == PNG
    else:
        with pytest.raises(ForbiddenURL, match="redirects"):
            await fetcher.fetch(f"http://images.example.com/{hops}", field="f")


async def test_redirect_without_location_and_error_status() -> None:
    fetcher, _ = _mock_fetcher(lambda r: httpx.Response(302))
    with pytest.raises(FetchError, match="Location"):
        await fetcher.fetch("http://images.example.com/x", field="f")
    fetcher, _ = _mock_fetcher(lambda r: httpx.Response(404))
    with pytest.raises(FetchError, match="404"):
        await fetcher.fetch("http://images.example.com/x", field="f")


@pytest.mark.parametrize(
    ("content_type", "ok"),
    [
        ("image/png", True),
        ("IMAGE/JPEG; charset=binary", True),
        ("application/octet-stream", True),
        ("text/html", False),
        ("image/svg+xml", False),
        (None, False),
    ],
)
async def test_content_type_is_checked(content_type: str | None, ok: bool) -> None:
    headers = {"Content-Type": content_type} if content_type else {}
    fetcher, _ = _mock_fetcher(lambda r: httpx.Response(200, headers=headers, content=PNG))
    if ok:
        assert await fetcher.fetch("http://images.example.com/x", field="f") == PNG
    else:
        with pytest.raises(FetchError, match="content type"):
            await fetcher.fetch("http://images.example.com/x", field="f")


async def test_declared_length_over_the_cap_is_refused_unread() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        headers = {"Content-Type": "image/png", "Content-Length": str(10**9)}
        return httpx.Response(200, headers=headers, content=b"")

    fetcher, _ = _mock_fetcher(handler, max_bytes=1000)
    with pytest.raises(PayloadTooLarge, match="1000000000") as info:
        await fetcher.fetch("http://images.example.com/x", field="rgb_url")
    assert info.value.field == "rgb_url"


async def test_transport_errors_map_to_fetch_errors() -> None:
    def timeout(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectTimeout("too slow", request=request)

    def refused(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused", request=request)

    def broken(request: httpx.Request) -> httpx.Response:
        raise httpx.RemoteProtocolError("peer closed", request=request)

    for handler, error in ((timeout, FetchTimeout), (refused, FetchError), (broken, FetchError)):
        fetcher, _ = _mock_fetcher(handler)
        with pytest.raises(error) as info:
            await fetcher.fetch("http://images.example.com/x", field="f")
        assert info.value.field == "f"


async def test_unresolvable_and_slow_names() -> None:
    fetcher, _ = _mock_fetcher(_png_response)
    with pytest.raises(FetchError, match="resolve"):
        await fetcher.fetch("http://nowhere.example.com/x", field="f")

    def slow(host: str) -> list[str]:
        time.sleep(0.3)
        return [PUBLIC_IP]

    fetcher = UrlFetcher(
        resolver=slow, transport=httpx.MockTransport(_png_response), connect_timeout_s=0.05
    )
    with pytest.raises(FetchTimeout, match="resolving"):
        await fetcher.fetch("http://images.example.com/x", field="f")


async def test_a_slow_drip_body_hits_the_total_timeout() -> None:
    async def drip() -> AsyncIterator[bytes]:
        while True:
            await asyncio.sleep(0.02)
            yield b"x"

    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200, headers={"Content-Type": "image/png"}, content=drip())

    fetcher, _ = _mock_fetcher(handler, total_timeout_s=0.2)
    with pytest.raises(FetchTimeout, match="longer than"):
        await fetcher.fetch("http://images.example.com/x", field="f")


async def test_the_request_deadline_ends_the_fetch_before_its_own_timeout() -> None:
    async def hang(request: httpx.Request) -> httpx.Response:
        await asyncio.sleep(30)
        return _png_response(request)

    fetcher = UrlFetcher(
        resolver=_resolver({"images.example.com": [PUBLIC_IP]}),
        transport=httpx.MockTransport(hang),
        read_timeout_s=20,
        total_timeout_s=20,
    )
    t0 = time.monotonic()
    with pytest.raises(DeadlineExceeded, match="deadline") as info:
        await fetcher.fetch("http://images.example.com/x", field="rgb_url", deadline=t0 + 0.3)
    assert 0.25 < time.monotonic() - t0 < 2.0
    assert info.value.field == "rgb_url"
    with pytest.raises(DeadlineExceeded):  # already past: nothing is sent
        await fetcher.fetch("http://images.example.com/x", field="f", deadline=t0)
    # a later deadline leaves the fetch's own limit in charge (and its error)
    short = UrlFetcher(
        resolver=_resolver({"images.example.com": [PUBLIC_IP]}),
        transport=httpx.MockTransport(hang),
        total_timeout_s=0.2,
    )
    with pytest.raises(FetchTimeout):
        await short.fetch("http://images.example.com/x", field="f", deadline=t0 + 60)


_LOCATIONS = [
    "data:,hi",
    "javascript:alert(1)",
    "mailto:a@b",
    "urn:isbn:1",
    "a:b",
    "gopher://x/",
    "file:///etc/passwd",
    "ftp://x",
    "https:",
    "http://[::1",
    "::",
    "\x00",
    "http://" + "a" * 70_000,
]


@pytest.mark.parametrize("location", _LOCATIONS)
async def test_a_redirect_anywhere_but_http_is_a_refusal(location: str) -> None:
    fetcher, seen = _mock_fetcher(_redirecting({"/x.png": location}))
    with pytest.raises(FetchError) as info:
        await fetcher.fetch("http://images.example.com/x.png", field="rgb_url")
    assert info.value.field == "rgb_url" and len(info.value.detail) < 300
    assert len(seen) == 1


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(
    location=st.text(st.characters(blacklist_categories=("Cs",)), max_size=80).map(str.encode)
    | st.binary(max_size=80)
)
async def test_any_location_header_is_followed_or_refused_never_raised(location: bytes) -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/x.png":
            return httpx.Response(302, headers=[(b"Location", location)])
        return _png_response(request)

    fetcher, _ = _mock_fetcher(handler, max_redirects=1)
    try:
        assert await fetcher.fetch("http://images.example.com/x.png", field="f") == PNG
    except SextantError as exc:
        assert exc.field == "f" and len(exc.detail) < 300


async def test_errors_do_not_carry_what_the_remote_sent_unbounded() -> None:
    def html(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200, headers={"Content-Type": "text/" + "x" * 5000}, content=b"")

    fetcher, _ = _mock_fetcher(html)
    with pytest.raises(FetchError, match="content type") as info:
        await fetcher.fetch("http://images.example.com/x", field="f")
    assert len(info.value.detail) < 300
    with pytest.raises(ForbiddenURL) as bad:
        await fetcher.fetch("x" * 10_000 + "://images.example.com/", field="f")
    assert len(bad.value.detail) < 300


class _Settings:
    connect_timeout_s = 1.0
    read_timeout_s = 1.0
    total_timeout_s = 3.0
    max_bytes = 10
    allowed_content_types = ("image/png",)
    allow_hosts = ()
    allow_networks = ()
    max_redirects = 0


async def test_from_settings() -> None:
    fetcher = UrlFetcher.from_settings(
        _Settings(),
        resolver=_resolver({"images.example.com": [PUBLIC_IP]}),
        transport=httpx.MockTransport(_png_response),
    )
    with pytest.raises(PayloadTooLarge):
        await fetcher.fetch("http://images.example.com/x", field="f")


# --- a real server on 127.0.0.1 ---------------------------------------------------------


class _Handler(BaseHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # noqa: A002
        return None

    def _send(self, status: int, body: bytes = b"", **headers: str) -> None:
        self.send_response(status)
        for name, value in headers.items():
            self.send_header(name.replace("_", "-"), value)
        self.end_headers()
        self.wfile.write(body)

    def do_GET(self) -> None:  # noqa: N802
        url = urlparse(self.path)
        query = parse_qs(url.query)
        if url.path == "/img.png":
            self._send(200, PNG, Content_Type="image/png", Content_Length=str(len(PNG)))
        elif url.path == "/page.html":
            self._send(200, b"<html></html>", Content_Type="text/html")
        elif url.path == "/redirect":
            self._send(302, Location=query["to"][0])
        elif url.path.startswith("/chain/"):
            n = int(url.path.rsplit("/", 1)[1])
            self._send(302, Location=f"/chain/{n - 1}" if n > 0 else "/img.png")
        elif url.path == "/big":  # no Content-Length: the cap must hold while streaming
            self._send(200, Content_Type="image/png")
            for _ in range(64):
                self.wfile.write(b"\x00" * 16384)
        elif url.path == "/sleep":
            time.sleep(1.0)
            self._send(200, PNG, Content_Type="image/png")
        else:
            self._send(404)


class _QuietServer(ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request: object, client_address: object) -> None:
        return None  # clients that hang up early (caps, timeouts) are expected here


@pytest.fixture(scope="module")
def server_port() -> Iterator[int]:
    server = _QuietServer(("127.0.0.1", 0), _Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server.server_address[1]
    server.shutdown()
    server.server_close()


LOCAL = _resolver({"localhost": ["127.0.0.1"], "images.local": ["127.0.0.2", "127.0.0.1"]})


async def test_local_server_is_refused_by_default(server_port: int) -> None:
    with pytest.raises(ForbiddenURL, match="127.0.0.1 is not a public address .loopback"):
        await UrlFetcher(resolver=LOCAL).fetch(
            f"http://127.0.0.1:{server_port}/img.png", field="rgb_url"
        )
    with pytest.raises(ForbiddenURL, match="localhost is not a public address$"):
        await UrlFetcher(resolver=LOCAL).fetch(
            f"http://localhost:{server_port}/img.png", field="rgb_url"
        )


async def test_local_server_is_reached_when_allow_listed(server_port: int) -> None:
    ports = {"allow_ports": [server_port]}
    by_net = UrlFetcher(allow_networks=["127.0.0.0/8"], **ports)
    assert await by_net.fetch(f"http://127.0.0.1:{server_port}/img.png", field="f") == PNG
    by_host = UrlFetcher(allow_hosts=["localhost"], resolver=LOCAL, **ports)
    assert await by_host.fetch(f"http://localhost:{server_port}/img.png", field="f") == PNG


async def test_an_allow_listed_host_is_allowed_on_the_listed_ports_only(server_port: int) -> None:
    # the allow-list opens a private host for its image server, not for every service on it
    by_net = UrlFetcher(allow_networks=["127.0.0.0/8"])  # default ports: 80, 443
    with pytest.raises(ForbiddenURL, match=f"port {server_port} is not one"):
        await by_net.fetch(f"http://127.0.0.1:{server_port}/img.png", field="rgb_url")
    by_host = UrlFetcher(allow_hosts=["localhost"], resolver=LOCAL, allow_ports=[server_port + 1])
    with pytest.raises(ForbiddenURL, match=f"port {server_port} is not one") as info:
        await by_host.fetch(f"http://localhost:{server_port}/img.png", field="rgb_url")
    assert "127.0.0.1" not in info.value.detail
    # public addresses are not limited: the rule is for what only the allow-list opens
    public, _ = _mock_fetcher(_png_response)
    assert await public.fetch("http://images.example.com:8080/x.png", field="f") == PNG
    with pytest.raises(ValueError, match="allow_ports"):
        UrlFetcher(allow_ports=[0])


async def test_refused_address_falls_back_to_the_next_checked_one(server_port: int) -> None:
    # images.local answers 127.0.0.2 first, where nothing listens on this port.
    fetcher = UrlFetcher(allow_networks=["127.0.0.0/8"], resolver=LOCAL, allow_ports=[server_port])
    assert await fetcher.fetch(f"http://images.local:{server_port}/img.png", field="f") == PNG


async def test_local_redirects(server_port: int) -> None:
    base = f"http://localhost:{server_port}"
    fetcher = UrlFetcher(allow_hosts=["localhost"], resolver=LOCAL, allow_ports=[server_port])
    same_host = f"{base}/redirect?to={base}/img.png"
    assert await fetcher.fetch(same_host, field="f") == PNG
    to_ip = f"{base}/redirect?to=http://127.0.0.1:{server_port}/img.png"
    with pytest.raises(ForbiddenURL, match="loopback"):
        await fetcher.fetch(to_ip, field="f")
    assert await fetcher.fetch(f"{base}/chain/2", field="f") == PNG  # 3 redirects
    with pytest.raises(ForbiddenURL, match="redirects"):
        await fetcher.fetch(f"{base}/chain/3", field="f")


async def test_local_byte_cap_content_type_and_timeout(server_port: int) -> None:
    base = f"http://127.0.0.1:{server_port}"
    allowed = {"allow_networks": ["127.0.0.1/32"], "allow_ports": [server_port]}
    with pytest.raises(PayloadTooLarge):
        await UrlFetcher(max_bytes=100_000, **allowed).fetch(f"{base}/big", field="f")
    assert (
        len(await UrlFetcher(max_bytes=2**20, **allowed).fetch(f"{base}/big", field="f")) == 2**20
    )
    with pytest.raises(FetchError, match="text/html"):
        await UrlFetcher(**allowed).fetch(f"{base}/page.html", field="f")
    with pytest.raises(FetchTimeout) as info:
        await UrlFetcher(read_timeout_s=0.2, **allowed).fetch(f"{base}/sleep", field="rgb_url")
    assert info.value.field == "rgb_url"
    with pytest.raises(FetchError, match="404"):
        await UrlFetcher(**allowed).fetch(f"{base}/missing", field="f")


# --- TLS: connect to the checked IP, verify the certificate against the name ----------


@pytest.fixture(scope="module")
def tls_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[int, Path, list]]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl CLI not available to make a test certificate")
    folder = tmp_path_factory.mktemp("tls")
    cert, key = folder / "cert.pem", folder / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
         "-nodes", "-keyout", str(key), "-out", str(cert), "-days", "2",
         "-subj", "/CN=images.test", "-addext", "subjectAltName=DNS:images.test"],
        check=True, capture_output=True, timeout=60,
    )  # fmt: skip
    server_names: list[str | None] = []
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    context.load_cert_chain(cert, key)
    context.sni_callback = lambda sock, name, ctx: server_names.append(name)
    server = _QuietServer(("127.0.0.1", 0), _Handler)
    server.socket = context.wrap_socket(server.socket, server_side=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server.server_address[1], cert, server_names
    server.shutdown()
    server.server_close()


async def test_https_verifies_the_name_while_connecting_to_the_ip(tls_server: tuple) -> None:
    port, cert, server_names = tls_server
    trust = ssl.create_default_context(cafile=str(cert))
    resolver = _resolver({"images.test": ["127.0.0.1"], "other.test": ["127.0.0.1"]})
    fetcher = UrlFetcher(
        allow_networks=["127.0.0.0/8"], resolver=resolver, verify=trust, allow_ports=[port]
    )
    assert await fetcher.fetch(f"https://images.test:{port}/img.png", field="f") == PNG
    assert server_names[-1] == "images.test"
    with pytest.raises(FetchError, match="other.test"):
        await fetcher.fetch(f"https://other.test:{port}/img.png", field="f")
    untrusting = UrlFetcher(allow_networks=["127.0.0.0/8"], resolver=resolver, allow_ports=[port])
    with pytest.raises(FetchError):
        await untrusting.fetch(f"https://images.test:{port}/img.png", field="f")
