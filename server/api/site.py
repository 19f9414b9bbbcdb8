"""Who may talk to the server at all: requests for its own names only, and no state change
asked for by a browser page of another origin.

A browser runs any page's scripts against any address, 127.0.0.1 included. Two checks keep
those pages out, token or not:

- **Host.** A page on a name the attacker controls that resolves to 127.0.0.1 (DNS rebinding)
  sends its own name in `Host`; the server answers only to the names it is known by
  (`Settings.host_names`: the loopback names, the address it listens on, `--allowed-host`).
- **Origin.** A page of another origin (another port of localhost included) can send a POST
  without reading the answer (`fetch(url, {method: "POST", mode: "no-cors"})`). Browsers mark
  every such request with `Sec-Fetch-Site` and `Origin`; a state-changing method (anything but
  GET, HEAD, OPTIONS) that names another site in either is refused. Programs (the SDK, curl,
  workers) send neither and are not affected.

Every answer also carries `X-Content-Type-Options: nosniff`, so a browser never takes an
artifact or an error body for a page or a script.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .errors import send_error

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
# Sec-Fetch-Site values of a request the page itself made, or a person (a typed URL, a bookmark).
_OWN_SITE = frozenset({"same-origin", "none"})
_NOSNIFF = (b"x-content-type-options", b"nosniff")
_DEFAULT_PORTS = {"http": "80", "https": "443"}


def split_host(value: str) -> tuple[str, str]:
    """A Host header (or an Origin's netloc) as (lower-case name, port or "")."""
    value = value.strip().lower()
    if value.startswith("["):  # [::1]:8765
        name, _, rest = value[1:].partition("]")
        return name, rest.removeprefix(":")
    if value.count(":") == 1:
        name, _, port = value.partition(":")
        return name.rstrip("."), port
    return value.rstrip("."), ""  # a bare name, or a bare IPv6 address


class SiteGuardMiddleware:
    """403 for a Host the server does not answer to, and for a state-changing request from a
    page of another origin; nosniff on every answer. `names` None: any Host."""

    def __init__(self, app: ASGIApp, *, names: frozenset[str] | None) -> None:
        self.app = app
        self.names = names

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        problem = self.refusal(scope)
        if problem is not None:
            await send_error(send, 403, "forbidden", problem, headers=[_NOSNIFF])
            return

        async def with_nosniff(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), _NOSNIFF]
            await send(message)

        await self.app(scope, receive, with_nosniff)

    def refusal(self, scope: Scope) -> str | None:
        """Why this request is refused, or None."""
        headers = Headers(scope=scope)
        host = headers.get("host")
        if host is not None and self.names is not None and split_host(host)[0] not in self.names:
            return (
                f"this server does not answer to the name {split_host(host)[0]!r} (Host header); "
                f"it answers to {', '.join(sorted(self.names))}: add a name with --allowed-host "
                "or AUTORL_ALLOWED_HOSTS"
            )
        if scope["method"] in SAFE_METHODS:
            return None
        site = headers.get("sec-fetch-site")
        if site is not None and site.lower() not in _OWN_SITE:
            return (
                f"refused: a page of another site (Sec-Fetch-Site: {site}) may not change "
                "anything here; use the dashboard of this server, the SDK or the CLI"
            )
        origin = headers.get("origin")
        if origin is not None and not _same_origin(origin, host):
            return (
                f"refused: a page of another origin ({origin}) may not change anything here; use "
                "the dashboard of this server, the SDK or the CLI"
            )
        return None


def _same_origin(origin: str, host: str | None) -> bool:
    """`origin` (scheme://name[:port]) names the host and port the request was sent to. The
    scheme is not compared: behind a proxy that ends TLS the server sees http either way."""
    if host is None:
        return False
    parts = urlsplit(origin)
    if parts.scheme not in _DEFAULT_PORTS or not parts.netloc:
        return False  # "null" (a sandboxed page, a file) or no origin at all
    name, port = split_host(parts.netloc)
    host_name, host_port = split_host(host)
    default = _DEFAULT_PORTS[parts.scheme]
    return name == host_name and (port or default) == (host_port or default)
