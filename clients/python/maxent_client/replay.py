"""ReplayWriter: transitions to a maxent ReplayService in batches, each a unary InsertBatch call.

A batch crosses the wire as maxent's ``TransitionBatch``: structure-of-arrays, every float array
little-endian f32 bytes, row-major (n × dim); one byte (0 or 1) per ``terminated`` and per
``truncated`` flag, kept separate (a time-limit truncation bootstraps); and per-transition actor
id, episode id and policy version. A discrete action is one float holding its index.

Every batch is tagged for exactly-once delivery: the writer's producer id, an epoch (its start
time in microseconds) and the batch's number. A ``flush`` that raised (the service went away)
keeps the batch and its number; calling ``flush`` again resends it, and the service stores it
once even if the first copy had been made durable before the ack was lost.

Inserts are unary calls (``InsertBatch``), not the ``Insert`` stream: grpcio runs a stream on
daemon threads, and one frozen at interpreter exit while it holds the call's lock hangs the
program in that call's finalizer (see :mod:`maxent_client.policy`). A unary call starts and
ends in the caller's thread.
"""

import os
import socket
import threading
import time
import uuid
from dataclasses import dataclass
from typing import List, Optional

import grpc
import numpy as np

from maxent_client.channel import open_channel
from maxent_client._proto.maxent.v1 import common_pb2, replay_pb2, replay_pb2_grpc

@dataclass(frozen=True)
class TableInfo:
    name: str
    obs_dim: int
    act_dim: int
    capacity: int
    size: int
    inserted: int


def replay_info(
    addr: str, timeout_s: float = 10.0, token: Optional[str] = None, ca_cert: Optional[str] = None
) -> List[TableInfo]:
    """The tables a replay service holds, from its Info call."""
    ch = open_channel(addr, timeout_s, token=token, ca_cert=ca_cert)
    try:
        r = replay_pb2_grpc.ReplayServiceStub(ch).Info(replay_pb2.InfoRequest(), timeout=timeout_s)
        return [
            TableInfo(t.name, t.obs_dim, t.act_dim, t.capacity, t.size, t.inserted)
            for t in r.tables
        ]
    finally:
        ch.close()


def _f32le(rows: List[np.ndarray], dim: int) -> bytes:
    a = np.asarray(rows, dtype="<f4").reshape(len(rows), dim)
    return a.tobytes()


class ReplayWriter:
    """Buffers transitions and inserts them ``batch_size`` at a time; each insert waits for its
    ack (an ack means the batch is durable in the service's write-ahead log).

    ``obs_dim``/``act_dim`` default to the table's, read from the service's Info.
    """

    def __init__(
        self,
        addr: str,
        table: str = "replay",
        actor_id: int = 0,
        batch_size: int = 256,
        obs_dim: Optional[int] = None,
        act_dim: Optional[int] = None,
        timeout_s: float = 30.0,
        token: Optional[str] = None,
        ca_cert: Optional[str] = None,
        producer: Optional[str] = None,
    ):
        """``token`` and ``ca_cert`` as :class:`maxent_client.PolicyClient`'s (defaults from
        ``MAXENT_AUTH_TOKEN`` and ``MAXENT_TLS_CA``). ``producer`` names this writer for
        exactly-once inserts (default: unique to this writer, ``HOST/PID/RANDOM``); give a
        stable name only if no two writers with it ever run at once: a writer started later
        fences the earlier one (its inserts then fail with FAILED_PRECONDITION). ``""`` sends
        untagged batches (at least once)."""
        self.addr, self.table, self.actor_id = addr, table, int(actor_id)
        self.batch_size = int(batch_size)
        self.timeout_s = timeout_s
        if obs_dim is None or act_dim is None:
            tables = {t.name: t for t in replay_info(addr, timeout_s, token, ca_cert)}
            if table not in tables:
                raise ValueError(f"replay at {addr} has no table {table!r} (has {sorted(tables)})")
            obs_dim = tables[table].obs_dim if obs_dim is None else obs_dim
            act_dim = tables[table].act_dim if act_dim is None else act_dim
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self._channel = open_channel(addr, timeout_s, token=token, ca_cert=ca_cert)
        self._stub = replay_pb2_grpc.ReplayServiceStub(self._channel)
        self._next_id = 1
        self._lock = threading.Lock()
        self._clear()
        self.inserted = 0
        self.batches = 0
        self.duplicates = 0
        if producer is None:
            producer = f"{socket.gethostname()}/{os.getpid()}/{uuid.uuid4().hex[:8]}"
        self.producer = producer
        self.epoch = max(1, time.time_ns() // 1000) if producer else 0
        self._seq = 1
        # The batch being shipped, kept until acknowledged (resent with the same number).
        self._unacked: Optional[common_pb2.TransitionBatch] = None

    def _clear(self) -> None:
        self._obs, self._act, self._rew, self._next = [], [], [], []
        self._term, self._trunc, self._ep, self._ver = [], [], [], []

    def __len__(self) -> int:
        return len(self._rew)

    def add(
        self,
        obs,
        action,
        reward: float,
        next_obs,
        terminated: bool,
        truncated: bool,
        episode_id: int,
        policy_version: int = 0,
    ) -> None:
        """Buffers one transition; ships the buffer once it holds ``batch_size``."""
        o = np.asarray(obs, dtype=np.float32).ravel()
        a = np.asarray(action, dtype=np.float32).ravel()
        no = np.asarray(next_obs, dtype=np.float32).ravel()
        if o.size != self.obs_dim or no.size != self.obs_dim:
            raise ValueError(f"observation has {o.size} floats, the table wants {self.obs_dim}")
        if a.size != self.act_dim:
            raise ValueError(f"action has {a.size} floats, the table wants {self.act_dim}")
        self._obs.append(o)
        self._act.append(a)
        self._rew.append(np.float32(reward))
        self._next.append(no)
        self._term.append(1 if terminated else 0)
        self._trunc.append(1 if truncated else 0)
        self._ep.append(int(episode_id))
        self._ver.append(int(policy_version))
        if len(self) >= self.batch_size:
            self.flush()

    def wire_batch(self) -> common_pb2.TransitionBatch:
        """The buffered transitions as a wire ``TransitionBatch`` (the buffer is kept)."""
        n = len(self)
        return common_pb2.TransitionBatch(
            n=n,
            obs_dim=self.obs_dim,
            act_dim=self.act_dim,
            obs=_f32le(self._obs, self.obs_dim),
            action=_f32le(self._act, self.act_dim),
            reward=np.asarray(self._rew, dtype="<f4").tobytes(),
            next_obs=_f32le(self._next, self.obs_dim),
            terminated=bytes(self._term),
            truncated=bytes(self._trunc),
            actor_id=[self.actor_id] * n,
            episode_id=self._ep,
            policy_version=self._ver,
        )

    def flush(self) -> int:
        """Ships whatever is buffered and waits for its ack; returns the transitions stored.

        If it raises, the batch it was shipping is kept with its number and the next ``flush``
        (or ``close``) resends it first; transitions added meanwhile go in a later batch."""
        with self._lock:
            n = 0
            if self._unacked is None and len(self) > 0:
                self._unacked = self.wire_batch()
                self._clear()
            if self._unacked is not None:
                n += self._send(self._unacked)
                self._unacked = None
            if len(self) > 0:
                self._unacked = self.wire_batch()
                self._clear()
                n += self._send(self._unacked)
                self._unacked = None
            return n

    def _send(self, batch: common_pb2.TransitionBatch) -> int:
        req = replay_pb2.InsertRequest(
            table=self.table,
            batch=batch,
            request_id=self._next_id,
            timeout_ms=int(self.timeout_s * 1000),
            producer=self.producer,
            epoch=self.epoch,
            producer_seq=self._seq if self.producer else 0,
        )
        self._next_id += 1
        try:
            ack = self._stub.InsertBatch(req, timeout=self.timeout_s)
        except grpc.RpcError as e:
            if e.code() == grpc.StatusCode.UNIMPLEMENTED:
                raise ConnectionError(
                    f"the replay service at {self.addr} has no InsertBatch (a maxent older than this client): "
                    "upgrade the service"
                ) from e
            raise
        if ack.request_id != req.request_id:
            raise RuntimeError(f"ack for request {ack.request_id}, expected {req.request_id}")
        self.inserted += int(ack.inserted)
        self.duplicates += int(ack.duplicate)
        self.batches += 1
        self._seq += 1
        return int(ack.inserted)

    def close(self) -> None:
        """Flushes and closes the channel."""
        try:
            self.flush()
        finally:
            self._channel.close()

    def __enter__(self) -> "ReplayWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
