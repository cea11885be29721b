"""Server-side security of the Python services (the env host): the bearer token, checked in an
interceptor before a handler runs or a request body is decoded, and the rule that a server
facing a network needs one.

The rules are the Rust servers': a token is visible ASCII without spaces, at least
:data:`MIN_TOKEN_LEN` characters, and not one of the placeholders shipped in examples; the
health service stays open (probes carry no token); a server that listens beyond loopback
without a token refuses to start unless told ``--insecure``.
"""

import hmac
import ipaddress
import os
import secrets
from typing import Optional

import grpc

TOKEN_ENV = "MAXENT_AUTH_TOKEN"
TOKEN_FILE_ENV = "MAXENT_AUTH_TOKEN_FILE"
MIN_TOKEN_LEN = 32
# Tokens that appear in examples and manifests: never accepted, whatever their length.
PLACEHOLDER_TOKENS = frozenset({
    "replace-me-with-a-random-token",
    "changeme",
    "change-me",
    "secret",
    "token",
})
# Calls that need no token: health, so that probes and supervisors can ask.
OPEN_PREFIXES = ("/grpc.health.v1.Health/",)

MISSING = "missing bearer token: send 'authorization: Bearer <token>'"
BAD = "bad bearer token"


def new_token() -> str:
    """A random token: 32 bytes from the OS, hex (64 characters)."""
    return secrets.token_hex(32)


def check_token(t: str, where: str = "the auth token") -> str:
    """``t`` stripped, or ValueError saying what is wrong with it and how to make a good one."""
    t = t.strip()
    if not t:
        raise ValueError(f"{where} is empty")
    if not t.isascii() or any(c.isspace() or not c.isprintable() for c in t):
        raise ValueError(f"{where} must be visible ASCII without spaces")
    if t.lower() in PLACEHOLDER_TOKENS:
        raise ValueError(f"{where} is a placeholder from an example; make one with `maxent token new`")
    if len(t) < MIN_TOKEN_LEN:
        raise ValueError(
            f"{where} has {len(t)} characters, fewer than {MIN_TOKEN_LEN}; make one with `maxent token new` "
            "(or: python -c 'import secrets; print(secrets.token_hex(32))')"
        )
    return t


def load_token(token_file: Optional[str]) -> Optional[str]:
    """The token from ``token_file``, else from the file ``MAXENT_AUTH_TOKEN_FILE`` names (a
    mounted secret), else from ``MAXENT_AUTH_TOKEN``, else None; checked."""
    token_file = token_file or os.environ.get(TOKEN_FILE_ENV) or None
    if token_file:
        with open(token_file, encoding="utf-8") as f:
            return check_token(f.read(), f"the token in {token_file}")
    t = os.environ.get(TOKEN_ENV, "")
    return check_token(t, TOKEN_ENV) if t.strip() else None


def is_loopback(host: str) -> bool:
    """Whether ``host`` (as in HOST:PORT, brackets allowed) names only this machine."""
    h = host.strip().strip("[]")
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False  # a name, "", "0.0.0.0" or "::": may face a network


class BearerAuth(grpc.ServerInterceptor):
    """Refuses every call but health's unless it carries ``authorization: Bearer <token>``.

    It runs before the handler, and the refusing handler it hands grpc has no request
    deserializer, so a refused request's body is never decoded.
    """

    def __init__(self, token: str):
        self._want = f"Bearer {token}".encode()

    def intercept_service(self, continuation, details):
        handler = continuation(details)
        if handler is None or details.method.startswith(OPEN_PREFIXES):
            return handler
        got = None
        for key, value in details.invocation_metadata or ():
            if key == "authorization":
                got = value.encode() if isinstance(value, str) else bytes(value)
        if got is None:
            return _refusal(handler, MISSING)
        if not hmac.compare_digest(got, self._want):
            return _refusal(handler, BAD)
        return handler


def _refusal(handler, message: str):
    """A handler of ``handler``'s kind that answers UNAUTHENTICATED without reading a message."""

    def refuse(_request, context):
        context.abort(grpc.StatusCode.UNAUTHENTICATED, message)

    if handler.request_streaming and handler.response_streaming:
        return grpc.stream_stream_rpc_method_handler(refuse)
    if handler.request_streaming:
        return grpc.stream_unary_rpc_method_handler(refuse)
    if handler.response_streaming:
        return grpc.unary_stream_rpc_method_handler(refuse)
    return grpc.unary_unary_rpc_method_handler(refuse)
