"""PolicyClient: actions from a maxent PolicyService (``maxent serve``, or a learner's)."""

import atexit
import itertools
import queue
import threading
import weakref
from dataclasses import dataclass
from typing import Dict, NamedTuple, Optional

import grpc
import numpy as np

from maxent_client.channel import open_channel
from maxent_client._proto.maxent.v1 import policy_pb2, policy_pb2_grpc


@dataclass(frozen=True)
class SpaceInfo:
    """A maxent Space: a box (``low``/``high`` arrays) or a discrete space of ``n`` actions."""

    low: Optional[np.ndarray] = None
    high: Optional[np.ndarray] = None
    n: Optional[int] = None

    @property
    def discrete(self) -> bool:
        return self.n is not None

    @property
    def flat_dim(self) -> int:
        """Floats one row takes on the wire (a discrete action is one float: its index)."""
        return 1 if self.discrete else len(self.low)

    @staticmethod
    def from_proto(s) -> "SpaceInfo":
        kind = s.WhichOneof("kind")
        if kind == "box":
            return SpaceInfo(
                low=np.asarray(s.box.low, dtype=np.float32),
                high=np.asarray(s.box.high, dtype=np.float32),
            )
        if kind == "discrete":
            return SpaceInfo(n=int(s.discrete.n))
        raise ValueError("the service sent a Space with neither box nor discrete set")


@dataclass(frozen=True)
class PolicySpec:
    """What GetSpec says: the env, its spaces and the latest published policy version."""

    env_id: str
    observation_space: SpaceInfo
    action_space: SpaceInfo
    policy_version: int


class ActResult(NamedTuple):
    """Actions (``batch × action_dim`` float32), ``log π`` per row, and the acting version."""

    actions: np.ndarray
    log_probs: np.ndarray
    policy_version: int


class ActError(grpc.RpcError):
    """A request refused on ``ActStream``: the status ``Act`` would have raised (``code()``,
    ``details()``), so callers catch it as the ``grpc.RpcError`` of a unary call."""

    _CODES = {c.value[0]: c for c in grpc.StatusCode}

    def __init__(self, code, message: str):
        super().__init__(message)
        self._code = code if isinstance(code, grpc.StatusCode) else self._CODES.get(code, grpc.StatusCode.UNKNOWN)
        self._details = message

    def code(self):
        return self._code

    def details(self):
        return self._details

    def __str__(self):
        return f"{self._code.name}: {self._details}"


# Streams not closed yet: closed at interpreter exit, while their reader threads can still run.
_OPEN_STREAMS: "weakref.WeakSet" = weakref.WeakSet()


@atexit.register
def _close_open_streams() -> None:
    for stream in list(_OPEN_STREAMS):
        stream.close()


class _ActStream:
    """One open ``ActStream``: requests numbered and sent in; a reader thread hands each answer
    to the caller waiting for its id, so several threads may act at once on one stream.

    ``close`` cancels the call and waits for the reader to finish: a daemon reader left inside
    grpc's iterator when the interpreter shuts down can hold the call's lock forever, and the
    call's finalizer then waits for it (a hang at exit seen in CI). Streams still open at exit
    are closed by an ``atexit`` hook for the same reason.
    """

    def __init__(self, stub):
        self._requests: "queue.Queue" = queue.Queue()
        self._ids = itertools.count(1)
        self._waiting: Dict[int, "queue.Queue"] = {}
        self._lock = threading.Lock()
        self._failure: Optional[BaseException] = None
        self._call = stub.ActStream(iter(self._requests.get, None))
        self._reader = threading.Thread(target=self._read, name="act-stream", daemon=True)
        self._reader.start()
        _OPEN_STREAMS.add(self)

    def _read(self) -> None:
        try:
            for answer in self._call:
                with self._lock:
                    box = self._waiting.pop(answer.id, None)
                if box is not None:
                    box.put(answer)
            failure: BaseException = ActError(grpc.StatusCode.UNAVAILABLE, "the server ended ActStream")
        except grpc.RpcError as e:
            failure = e
        with self._lock:
            self._failure = failure
            boxes, self._waiting = list(self._waiting.values()), {}
        for box in boxes:
            box.put(failure)

    def alive(self) -> bool:
        return self._failure is None

    def act(self, request, timeout_s: float):
        box: "queue.Queue" = queue.Queue(maxsize=1)
        i = next(self._ids)
        with self._lock:
            if self._failure is not None:
                raise self._failure
            self._waiting[i] = box
        self._requests.put(policy_pb2.ActStreamRequest(id=i, request=request))
        try:
            answer = box.get(timeout=timeout_s)
        except queue.Empty:
            with self._lock:
                self._waiting.pop(i, None)
            raise ActError(grpc.StatusCode.DEADLINE_EXCEEDED, f"no answer on ActStream within {timeout_s} s") from None
        if isinstance(answer, BaseException):
            raise answer
        if answer.code != 0:
            raise ActError(answer.code, answer.message)
        return answer.response

    def close(self) -> None:
        _OPEN_STREAMS.discard(self)
        self._requests.put(None)
        self._call.cancel()
        if self._reader is not threading.current_thread():
            # The cancelled call ends the reader's iteration at once.
            self._reader.join(timeout=10.0)


class PolicyClient:
    """A blocking client of PolicyService.

    >>> with PolicyClient("http://127.0.0.1:50061") as pi:
    ...     spec = pi.spec()
    ...     r = pi.act(np.zeros((4, 3), np.float32), deterministic=True)
    ...     r.actions.shape
    (4, 1)
    """

    def __init__(
        self,
        addr: str,
        timeout_s: float = 30.0,
        connect_s: float = 10.0,
        token: Optional[str] = None,
        ca_cert: Optional[str] = None,
        stream: bool = True,
    ):
        """``token``: the bearer token of a server started with ``--auth-token-file`` (default:
        ``MAXENT_AUTH_TOKEN``); ``ca_cert``: the PEM CA an ``https://`` server's certificate is
        checked against (default: ``MAXENT_TLS_CA``). ``stream``: act over one ``ActStream``
        (opened by the first ``act``, reopened after it broke; a server without it gets unary
        ``Act`` calls), or, with False, always with unary calls."""
        self.addr = addr
        self.timeout_s = timeout_s
        self._channel = open_channel(addr, connect_s, token=token, ca_cert=ca_cert)
        self._stub = policy_pb2_grpc.PolicyServiceStub(self._channel)
        self._obs_dim: Optional[int] = None
        self._use_stream = stream
        self._stream: Optional[_ActStream] = None
        self._stream_lock = threading.Lock()

    def spec(self) -> PolicySpec:
        r = self._stub.GetSpec(policy_pb2.GetSpecRequest(), timeout=self.timeout_s)
        spec = PolicySpec(
            env_id=r.env_id,
            observation_space=SpaceInfo.from_proto(r.observation_space),
            action_space=SpaceInfo.from_proto(r.action_space),
            policy_version=int(r.policy_version),
        )
        self._obs_dim = spec.observation_space.flat_dim
        return spec

    def act(self, observations, deterministic: bool = True) -> ActResult:
        """Actions for a batch of observations (``batch × obs_dim``; one 1-D row is a batch of 1).

        ``deterministic=True`` is the policy's mode, ``False`` a sample from it. A bad request
        raises ``grpc.RpcError`` with status INVALID_ARGUMENT and the server's reason.
        """
        obs = np.asarray(observations, dtype=np.float32)
        if obs.ndim == 1:
            if self._obs_dim is None:
                self.spec()
            obs = obs.reshape(-1, self._obs_dim)
        if obs.ndim != 2:
            raise ValueError(f"observations must be (batch, obs_dim), got shape {obs.shape}")
        batch = obs.shape[0]
        request = policy_pb2.ActRequest(
            observations=obs.ravel().tolist(),
            batch_size=batch,
            deterministic=deterministic,
        )
        r = self._act(request)
        actions = np.asarray(r.actions, dtype=np.float32)
        dim = int(r.action_dim) if r.action_dim else (actions.size // max(batch, 1))
        return ActResult(
            actions=actions.reshape(batch, dim),
            log_probs=np.asarray(r.log_probs, dtype=np.float32),
            policy_version=int(r.policy_version),
        )

    def _act(self, request):
        """One request: over the stream when there is one (opening it if needed), else unary."""
        if self._use_stream:
            with self._stream_lock:
                if self._stream is None or not self._stream.alive():
                    self._stream = _ActStream(self._stub)
                stream = self._stream
            try:
                return stream.act(request, self.timeout_s)
            except grpc.RpcError as e:
                if e.code() != grpc.StatusCode.UNIMPLEMENTED:
                    raise
                self._use_stream = False  # a server without ActStream
                stream.close()
        return self._stub.Act(request, timeout=self.timeout_s)

    def close(self) -> None:
        with self._stream_lock:
            if self._stream is not None:
                self._stream.close()
                self._stream = None
        self._channel.close()

    def __enter__(self) -> "PolicyClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
