"""PolicyClient: actions from a maxent PolicyService (``maxent serve``, or a learner's).

Every call is unary (``GetSpec``, ``Act``), made and completed in the caller's thread. The
client never opens ``ActStream``: grpcio runs a stream on background threads (one feeding the
requests, one per channel dispatching events), and a daemon thread that the interpreter freezes
at exit while it holds a call's lock makes that call's finalizer wait forever, so a program
could print its last line and never exit. With unary calls no thread of the client's exists
to be frozen, whatever the program forgot to close.
"""

from dataclasses import dataclass
from typing import NamedTuple, Optional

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
    ):
        """``token``: the bearer token of a server started with ``--auth-token-file`` (default:
        ``MAXENT_AUTH_TOKEN``); ``ca_cert``: the PEM CA an ``https://`` server's certificate is
        checked against (default: ``MAXENT_TLS_CA``). The client is safe to share between
        threads (each call is its own unary RPC)."""
        self.addr = addr
        self.timeout_s = timeout_s
        self._channel = open_channel(addr, connect_s, token=token, ca_cert=ca_cert)
        self._stub = policy_pb2_grpc.PolicyServiceStub(self._channel)
        self._obs_dim: Optional[int] = None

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
        r = self._stub.Act(request, timeout=self.timeout_s)
        actions = np.asarray(r.actions, dtype=np.float32)
        dim = int(r.action_dim) if r.action_dim else (actions.size // max(batch, 1))
        return ActResult(
            actions=actions.reshape(batch, dim),
            log_probs=np.asarray(r.log_probs, dtype=np.float32),
            policy_version=int(r.policy_version),
        )

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "PolicyClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
