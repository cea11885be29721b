"""Endpoint strings to gRPC channels: maxent's URLs (``http://HOST:PORT``, ``https://HOST:PORT``,
``unix:PATH`` for a server's Unix socket such as ``maxent serve --uds PATH``) or bare
``HOST:PORT``, with the bearer token and the TLS CA that maxent's servers take.

A token (``token=`` or the environment variable ``MAXENT_AUTH_TOKEN``, as ``maxent --auth-token``
sets it) goes on every call as ``authorization: Bearer <token>``. ``https://`` speaks TLS,
trusting the PEM CA in ``ca_cert=`` or ``MAXENT_TLS_CA`` (else gRPC's default roots).
"""

import os
from typing import Optional

import grpc

TOKEN_ENV = "MAXENT_AUTH_TOKEN"
CA_ENV = "MAXENT_TLS_CA"


def target_of(addr: str) -> str:
    """The gRPC target for ``addr``: ``http://h:p``, ``https://h:p`` and ``grpc://h:p`` become
    ``h:p``; ``unix:PATH`` (and ``unix:///ABSOLUTE``) is gRPC's own Unix-socket target and stays.

    ``shm://`` and other schemes are refused: shared memory is for the Rust processes.
    """
    a = addr.strip()
    if a.startswith("unix:"):
        if a in ("unix:", "unix://"):
            raise ValueError(f"{addr!r}: unix:PATH needs a socket path")
        return a
    for scheme in ("http://", "https://", "grpc://"):
        if a.startswith(scheme):
            a = a[len(scheme):]
    if "://" in a:
        raise ValueError(
            f"{addr!r}: this client speaks http://HOST:PORT, https://HOST:PORT, unix:PATH or HOST:PORT"
        )
    return a.rstrip("/")


class _Bearer(
    grpc.UnaryUnaryClientInterceptor,
    grpc.UnaryStreamClientInterceptor,
    grpc.StreamUnaryClientInterceptor,
    grpc.StreamStreamClientInterceptor,
):
    """Adds ``authorization: Bearer <token>`` to every call (plain or TLS channel alike)."""

    def __init__(self, token: str):
        self._md = ("authorization", f"Bearer {token}")

    def _details(self, d):
        # grpc hands interceptors its call details as a namedtuple.
        return d._replace(metadata=list(d.metadata or []) + [self._md])

    def intercept_unary_unary(self, cont, details, request):
        return cont(self._details(details), request)

    def intercept_unary_stream(self, cont, details, request):
        return cont(self._details(details), request)

    def intercept_stream_unary(self, cont, details, requests):
        return cont(self._details(details), requests)

    def intercept_stream_stream(self, cont, details, requests):
        return cont(self._details(details), requests)


def _token(token: Optional[str]) -> Optional[str]:
    t = token if token is not None else os.environ.get(TOKEN_ENV, "")
    t = t.strip()
    if not t:
        return None
    if any(c.isspace() for c in t) or not t.isascii():
        raise ValueError("the auth token must be printable ASCII without spaces")
    return t


def _wait_ready(ch: grpc.Channel, addr: str, wait_s: float) -> None:
    """Waits until a server answers on ``ch``: one health ``Check`` with wait-for-ready, any
    status but UNAVAILABLE or DEADLINE_EXCEEDED meaning a server is there (UNIMPLEMENTED on a
    server without health, UNAUTHENTICATED on one that wants a token for it).

    Not ``grpc.channel_ready_future``: that subscribes a daemon thread to the channel's
    connectivity, and no grpcio thread of this client may be running when the program exits
    (maxent_client.policy says why). A unary call completes in this thread.
    """
    check = ch.unary_unary("/grpc.health.v1.Health/Check")  # bytes in, bytes out
    try:
        check(b"", timeout=wait_s, wait_for_ready=True)  # b"": HealthCheckRequest(service="")
    except grpc.RpcError as e:
        if e.code() in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED):
            ch.close()
            raise ConnectionError(f"no gRPC server answered at {addr} within {wait_s} s") from None


def open_channel(
    addr: str,
    wait_s: float = 10.0,
    token: Optional[str] = None,
    ca_cert: Optional[str] = None,
) -> grpc.Channel:
    """A channel to ``addr`` (TLS for ``https://``), waited on until it is ready (at most
    ``wait_s``), sending ``token`` (default: ``MAXENT_AUTH_TOKEN``) on every call."""
    opts = [
        ("grpc.max_receive_message_length", 64 << 20),
        ("grpc.max_send_message_length", 64 << 20),
    ]
    target = target_of(addr)
    if target.startswith("unix:"):
        # gRPC C-core sends the socket's path as :authority, which the HTTP/2 stack of maxent's
        # servers refuses as malformed (RST_STREAM, PROTOCOL_ERROR): name a host instead.
        opts.append(("grpc.default_authority", "localhost"))
    if addr.strip().startswith("https://"):
        ca = ca_cert or os.environ.get(CA_ENV) or None
        roots = open(ca, "rb").read() if ca else None
        ch = grpc.secure_channel(target, grpc.ssl_channel_credentials(root_certificates=roots), options=opts)
    else:
        ch = grpc.insecure_channel(target, options=opts)
    tok = _token(token)
    if wait_s > 0:
        _wait_ready(ch, addr, wait_s)
    if tok is not None:
        ch = grpc.intercept_channel(ch, _Bearer(tok))
    return ch
