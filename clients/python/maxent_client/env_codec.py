"""Gymnasium spaces to and from EnvService's wire format (used by the env host).

EnvService (``proto/proto/maxent/v1/env.proto``) carries only two kinds of space, Box and
Discrete, and every array as little-endian f32 bytes, row-major (K copies x dim):

- a Box of any shape is flattened to ``dim = prod(shape)`` floats per copy; its bounds go out as
  f32 (possibly +-inf);
- a Discrete(n, start) is one float per copy holding the *index* ``value - start``, so the wire
  always sees the integers ``0..n-1`` (``DiscreteSpace.n``).

A codec turns a batch of observations into one ``(K, dim)`` float32 array (``encode_batch``,
``encode_one`` for one copy's final observation), and checks and decodes the ``actions`` bytes
of a Step into what the vector env's ``step`` takes (``decode_actions``), raising
:class:`ActionError` with a message naming the offending copy. Everything is whole-array numpy:
no Python loop over elements.
"""

from __future__ import annotations

from typing import Union

import numpy as np
from gymnasium import spaces

from maxent_client._proto.maxent.v1 import common_pb2

WIRE_F32 = np.dtype("<f4")


class UnsupportedSpace(ValueError):
    """The environment has a space EnvService cannot carry (only Box and Discrete are served)."""


class ActionError(ValueError):
    """The actions of a Step do not fit the action space (length, bounds, finiteness)."""


class BoxCodec:
    """A ``gymnasium.spaces.Box``: ``dim = prod(shape)`` f32 per copy."""

    def __init__(self, space: spaces.Box):
        self.space = space
        self.shape = tuple(space.shape)
        self.dim = int(np.prod(self.shape, dtype=np.int64))
        self.dtype = np.dtype(space.dtype)
        # The bounds as the client is told them (f32), and the ones actions are checked against.
        self.low32 = np.asarray(space.low, dtype=np.float32).reshape(self.dim)
        self.high32 = np.asarray(space.high, dtype=np.float32).reshape(self.dim)
        # An f32 action inside the f32 bounds may still be a hair outside the space's own bounds
        # (float64 bounds, or an integer box): clip after casting, where that can happen.
        self._clip = self.dtype != np.float32
        # With finite bounds one comparison also refuses NaN and +-inf (they compare False).
        self._bounded = bool(np.isfinite(self.low32).all() and np.isfinite(self.high32).all())

    def to_proto(self) -> common_pb2.Space:
        return common_pb2.Space(
            box=common_pb2.BoxSpace(low=self.low32.tolist(), high=self.high32.tolist())
        )

    def encode_batch(self, batch: np.ndarray, num_envs: int) -> np.ndarray:
        """``(K, *shape)`` observations -> ``(K, dim)`` little-endian f32."""
        return np.asarray(batch, dtype=WIRE_F32).reshape(num_envs, self.dim)

    def encode_one(self, obs) -> np.ndarray:
        """One copy's observation -> ``(dim,)`` little-endian f32."""
        return np.asarray(obs, dtype=WIRE_F32).reshape(self.dim)

    def decode_actions(self, data: bytes, num_envs: int) -> np.ndarray:
        a = _frombuffer(data, num_envs, self.dim)
        inside = (a >= self.low32) & (a <= self.high32)
        if not (inside.all() if self._bounded else (inside & np.isfinite(a)).all()):
            self._refuse(a)
        out = a.astype(self.dtype).reshape((num_envs,) + self.shape)  # a writable copy
        if self._clip:
            np.clip(out, self.space.low, self.space.high, out=out)
        return out


    def _refuse(self, a: np.ndarray) -> None:
        """Raises ActionError naming the first copy whose action is not finite or out of bounds."""
        finite = np.isfinite(a)
        if not finite.all():
            i, j = np.argwhere(~finite)[0]
            raise ActionError(f"action of copy {i} is not finite: component {j} is {float(a[i, j])}")
        i, j = np.argwhere((a < self.low32) | (a > self.high32))[0]
        raise ActionError(
            f"action of copy {i} is outside the action space: component {j} is {float(a[i, j])!r}, "
            f"bounds [{float(self.low32[j])!r}, {float(self.high32[j])!r}]"
        )


class DiscreteCodec:
    """A ``gymnasium.spaces.Discrete``: one f32 per copy holding the index ``value - start``."""

    dim = 1

    def __init__(self, space: spaces.Discrete):
        self.space = space
        self.n = int(space.n)
        self.start = int(space.start)

    def to_proto(self) -> common_pb2.Space:
        return common_pb2.Space(discrete=common_pb2.DiscreteSpace(n=self.n))

    def encode_batch(self, batch: np.ndarray, num_envs: int) -> np.ndarray:
        idx = np.asarray(batch, dtype=np.int64).reshape(num_envs, 1) - self.start
        return idx.astype(WIRE_F32)

    def encode_one(self, obs) -> np.ndarray:
        return np.asarray([int(obs) - self.start], dtype=WIRE_F32)

    def decode_actions(self, data: bytes, num_envs: int) -> np.ndarray:
        a = _frombuffer(data, num_envs, 1).reshape(num_envs)
        ok = np.isfinite(a) & (a == np.floor(a)) & (a >= 0) & (a < self.n)
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            raise ActionError(
                f"action of copy {i} is {float(a[i])!r}: a Discrete({self.n}) action is an integer index "
                f"in 0..{self.n - 1}"
            )
        return a.astype(np.int64) + self.start


SpaceCodec = Union[BoxCodec, DiscreteCodec]


def codec_for(space: spaces.Space, role: str) -> SpaceCodec:
    """The codec of ``space``; ``role`` ("observation" or "action") names it in the error."""
    if isinstance(space, spaces.Box):
        return BoxCodec(space)
    if isinstance(space, spaces.Discrete):
        return DiscreteCodec(space)
    raise UnsupportedSpace(
        f"the {role} space is {type(space).__name__} ({space}): the env host serves only Box "
        f"and Discrete spaces (flatten others with a wrapper, e.g. "
        f"gymnasium.wrappers.FlattenObservation, in an env of your own)"
    )


def _frombuffer(data: bytes, num_envs: int, dim: int) -> np.ndarray:
    """``data`` as a read-only ``(K, dim)`` f32 view, after checking its length."""
    want = num_envs * dim * 4
    if len(data) != want:
        raise ActionError(
            f"actions are {len(data)} bytes; {num_envs} copies x {dim} f32 = {want} bytes expected"
        )
    return np.frombuffer(data, dtype=WIRE_F32).reshape(num_envs, dim)
