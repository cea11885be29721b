"""Endpoint strings to gRPC channels: maxent's URLs (``http://HOST:PORT``) or bare ``HOST:PORT``."""

import grpc


def target_of(addr: str) -> str:
    """The gRPC target for ``addr``: ``http://h:p`` and ``grpc://h:p`` become ``h:p``.

    ``https://`` and ``shm://`` are refused: this client speaks plain gRPC only.
    """
    a = addr.strip()
    for scheme in ("http://", "grpc://"):
        if a.startswith(scheme):
            a = a[len(scheme):]
    if "://" in a:
        raise ValueError(f"{addr!r}: this client speaks http://HOST:PORT (or HOST:PORT) only")
    return a.rstrip("/")


def open_channel(addr: str, wait_s: float = 10.0) -> grpc.Channel:
    """An insecure channel to ``addr``, waited on until it is ready (at most ``wait_s``)."""
    opts = [
        ("grpc.max_receive_message_length", 64 << 20),
        ("grpc.max_send_message_length", 64 << 20),
    ]
    ch = grpc.insecure_channel(target_of(addr), options=opts)
    if wait_s > 0:
        try:
            grpc.channel_ready_future(ch).result(timeout=wait_s)
        except grpc.FutureTimeoutError:
            ch.close()
            raise ConnectionError(f"no gRPC server answered at {addr} within {wait_s} s") from None
    return ch
