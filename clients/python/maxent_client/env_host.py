"""The environment host: Gymnasium environments served over maxent's EnvService (gRPC).

    python -m maxent_client.env_host --listen 127.0.0.1:0 [--vector sync|async]

Once serving, it prints exactly one line to stdout, ``{"listening": "HOST:PORT", "pid": N}``
(with ``"step_socket": PATH`` added when it was started with ``--step-socket PATH``), and
flushes it (a supervisor, e.g. ``maxent --env gym:ID``, spawns the host and reads that line
to learn the port); everything else, its own log and whatever the environments print, goes to
stderr. SIGTERM or SIGINT stops it gracefully: it reports NOT_SERVING, finishes the calls in
flight and closes every session.

Each ``CreateSession`` makes K copies of one environment, stepped together by a
``gymnasium.vector`` env (``SyncVectorEnv``, or ``AsyncVectorEnv`` with ``--vector async``: one
worker process per copy) in the same-step autoreset mode: when copy i's episode ends in a Step,
its ``obs`` row is already the next episode's first observation and its ``final_obs`` row the
last observation of the episode that ended (Gymnasium hands that back in
``infos["final_obs"][i]``, masked by ``infos["_final_obs"]``). Ids in Gymnasium's
``module:EnvId`` form import the module first, so a user's own package registers its
environments without maxent knowing it. See ``proto/proto/maxent/v1/env.proto`` for the contract
and the error codes; the host keeps serving its other sessions through every error.

Steps come as unary ``Step`` calls or over one ``StepStream`` per client (a response per
request, in order; a Python gRPC server spent about half the CPU on a stream message that it
spent on a call, in an echo test). With ``--step-socket PATH`` the host also steps sessions over a Unix socket,
env.proto's local step channel: one ``EnvStepRequest`` frame in, one ``EnvStepReply`` frame
out, no gRPC at all. ``maxent --env gym:ID`` starts its hosts that way, in a private
directory. The socket thread polls for the next request for ``--spin-us`` (yielding the core)
before it blocks: on a virtual machine a woken thread costs more than the step it waited for.

Security: with ``--auth-token-file FILE`` (or ``MAXENT_AUTH_TOKEN``) every call but health's
needs ``authorization: Bearer TOKEN``, checked before the request is decoded; ``--tls-cert`` and
``--tls-key`` serve TLS; listening beyond loopback without a token is refused unless
``--insecure``. A ``module:EnvId`` id imports its module only if the operator named it with
``--allow-module``, and clients pass only the constructor kwargs named with ``--allow-kwarg``
(PERMISSION_DENIED otherwise, before anything is imported or made). Sessions are capped
(``--max-sessions``, RESOURCE_EXHAUSTED past it; ``--max-envs`` copies each) and closed after
``--session-idle-s`` without a call; requests are bounded (``--max-request-bytes``).

Besides EnvService it serves the standard gRPC health service (``grpc.health.v1``: SERVING for
"" and "maxent.v1.EnvService") and server reflection, so generic clients (grpcurl and the like)
can list and call it.

It needs gymnasium (>= 1.1), grpcio-health-checking and grpcio-reflection: the package's
``gymnasium`` extra (``pip install 'maxent-client[gymnasium]'``), or ``[mujoco]`` for MuJoCo.
"""

from __future__ import annotations

import argparse
import difflib
import functools
import importlib
import importlib.util
import json
import logging
import multiprocessing
import os
import platform
import signal
import socket
import sys
import threading
import time
import uuid
from concurrent import futures
from typing import Callable, Dict, List, Optional

import grpc
import numpy as np

from maxent_client import security
from maxent_client._proto.maxent.v1 import env_pb2, env_pb2_grpc

try:
    import gymnasium
    from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv
    from grpc_health.v1 import health, health_pb2, health_pb2_grpc
    from grpc_reflection.v1alpha import reflection

    from maxent_client.env_codec import ActionError, UnsupportedSpace, codec_for

    _MISSING: Optional[ImportError] = None
except ImportError as _e:  # reported by main() (or by EnvHost) with what to install
    _MISSING = _e

log = logging.getLogger("maxent_client.env_host")

SERVICE_NAME = "maxent.v1.EnvService"
INSTALL_HINT = (
    "the env host needs gymnasium (>= 1.1), grpcio-health-checking and grpcio-reflection: "
    "pip install 'maxent-client[gymnasium]' (or 'maxent-client[mujoco]' for the MuJoCo "
    "environments; from a checkout: pip install './clients/python[mujoco]')"
)
# Answers may be large (K copies of a big observation); requests are actions, seeds and ids.
MAX_MESSAGE_BYTES = 256 << 20
DEFAULT_MAX_REQUEST_BYTES = 4 << 20
MAX_ID_CHARS = 256
MAX_KWARGS_CHARS = 64 << 10


def require_host_packages() -> None:
    """Raises ImportError saying what to install when the host's packages are missing."""
    if _MISSING is not None:
        raise ImportError(f"{INSTALL_HINT} (import failed: {_MISSING})") from _MISSING


class RpcFailure(Exception):
    """A request that fails with a gRPC status: raised inside a handler, sent by :func:`_rpc`."""

    def __init__(self, code: grpc.StatusCode, message: str):
        super().__init__(message)
        self.code = code
        self.message = message


def _invalid(msg: str) -> RpcFailure:
    return RpcFailure(grpc.StatusCode.INVALID_ARGUMENT, msg)


def _precondition(msg: str) -> RpcFailure:
    return RpcFailure(grpc.StatusCode.FAILED_PRECONDITION, msg)


def _describe(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


def _clip(message: str, limit: int = 2000) -> str:
    """A status message short enough for gRPC's trailing metadata."""
    return message if len(message) <= limit else message[: limit - 15] + " ... (clipped)"


def _rpc(method: Callable) -> Callable:
    """Turns an ``RpcFailure`` (or an unexpected exception) in a handler into a gRPC status."""

    @functools.wraps(method)
    def handler(self, request, context):
        try:
            return method(self, request)
        except RpcFailure as f:
            log.warning("%s: %s: %s", method.__name__, f.code.name, f.message)
            context.abort(f.code, _clip(f.message))
        except Exception as e:  # a bug in the host itself: say so, keep serving
            log.exception("%s failed", method.__name__)
            context.abort(grpc.StatusCode.INTERNAL, _clip(f"env host error in {method.__name__}: {_describe(e)}"))

    return handler


# --- making environments ---------------------------------------------------------------------

_mujoco_log_routed = False


def route_mujoco_log() -> None:
    """Sends MuJoCo's warnings to this process's log instead of ``./MUJOCO_LOG.TXT``.

    MuJoCo's default warning handler appends to MUJOCO_LOG.TXT in the working directory (no
    environment variable moves it); installing a handler of our own replaces that. Done once
    per process (the host, and every AsyncVectorEnv worker), and only where mujoco is installed.
    """
    global _mujoco_log_routed
    if _mujoco_log_routed:
        return
    _mujoco_log_routed = True
    if importlib.util.find_spec("mujoco") is None:
        return
    try:
        import mujoco

        mujoco.set_mju_user_warning(_log_mujoco_warning)
    except Exception as e:  # an old or odd mujoco: its default handler stays
        log.debug("could not route MuJoCo warnings: %s", _describe(e))


def _log_mujoco_warning(message: str) -> None:
    log.warning("MuJoCo: %s", message)


def worker_context() -> str:
    """The multiprocessing start method of AsyncVectorEnv's workers.

    Never "fork": forking a process that runs gRPC's threads is unsafe. "forkserver" where the
    platform has it (workers fork from a clean server process that has gymnasium, this module
    and mujoco imported once, so a session's workers start fast), else "spawn".
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return "spawn"
    # Not this module itself: a worker runs the host's main module anew (as __mp_main__), and
    # finding it imported already makes runpy warn.
    preload = ["gymnasium", "grpc", "maxent_client.env_codec"]
    if importlib.util.find_spec("mujoco") is not None:
        preload.append("mujoco")
    multiprocessing.set_forkserver_preload(preload)  # takes effect when the server starts
    return "forkserver"


def make_env(env_id: str, render: bool, kwargs: dict):
    """One copy: ``gymnasium.make`` (module-level, so AsyncVectorEnv's workers can pickle it)."""
    if multiprocessing.parent_process() is not None and not logging.getLogger().handlers:
        logging.basicConfig(stream=sys.stderr, format="[env_host worker %(process)d] %(levelname)s %(message)s")
    route_mujoco_log()
    if render:
        return gymnasium.make(env_id, render_mode="rgb_array", **kwargs)
    return gymnasium.make(env_id, **kwargs)


def resolve_env_id(env_id: str, allowed_modules=frozenset()):
    """The registered EnvSpec of ``env_id``, importing the module of a ``module:EnvId`` id.

    The module must be one of ``allowed_modules`` (the operator's ``--allow-module``): else
    RpcFailure(PERMISSION_DENIED), before anything is imported. Raises
    RpcFailure(INVALID_ARGUMENT) for an id that does not resolve, with Gymnasium's own hint and
    the closest registered ids.
    """
    if not env_id:
        raise _invalid("env_id is empty")
    if len(env_id) > MAX_ID_CHARS:
        raise _invalid(f"env_id has {len(env_id)} characters, more than {MAX_ID_CHARS}")
    module, _, name = env_id.rpartition(":")
    if module:
        if module not in allowed_modules:
            raise RpcFailure(
                grpc.StatusCode.PERMISSION_DENIED,
                f"env id {env_id!r} names the module {module!r}, which this host does not import: "
                f"a host imports only the modules its operator named (start it with --allow-module {module})",
            )
        try:
            importlib.import_module(module)
        except Exception as e:
            raise _invalid(
                f"unknown env id {env_id!r}: its module {module!r} could not be imported "
                f"({_describe(e)})"
            ) from e
    spec = gymnasium.envs.registry.get(name)
    if spec is not None:
        return spec
    try:
        gymnasium.spec(name)
        hint = f"no registered env with id {name!r}"
    except Exception as e:
        hint = str(e)
    close = difflib.get_close_matches(name, list(gymnasium.envs.registry.keys()), n=3, cutoff=0.6)
    if close:
        near = "closest registered ids: " + ", ".join(close)
    else:
        near = (
            "no registered id is close; an env of your own package is named "
            "'your_package.module:YourEnv-v0' so that its module is imported first"
        )
    raise _invalid(f"unknown env id {env_id!r}: {hint} ({near})")


def _parse_kwargs(kwargs_json: str, allowed=frozenset()) -> dict:
    """The constructor kwargs of a CreateSession: a JSON object whose every key the operator
    allowed (``--allow-kwarg NAME``; ``*`` allows any)."""
    if not kwargs_json.strip():
        return {}
    if len(kwargs_json) > MAX_KWARGS_CHARS:
        raise _invalid(f"kwargs_json has {len(kwargs_json)} characters, more than {MAX_KWARGS_CHARS}")
    try:
        kwargs = json.loads(kwargs_json)
    except ValueError as e:
        raise _invalid(f"kwargs_json is not valid JSON ({e}): {kwargs_json[:200]!r}") from e
    if not isinstance(kwargs, dict):
        raise _invalid(f"kwargs_json must be a JSON object, got a JSON {type(kwargs).__name__}: {kwargs_json[:200]!r}")
    if "render_mode" in kwargs:
        raise _invalid("kwargs_json sets render_mode: use CreateSessionRequest.render instead")
    refused = sorted(k for k in kwargs if k not in allowed) if "*" not in allowed else []
    if refused:
        raise RpcFailure(
            grpc.StatusCode.PERMISSION_DENIED,
            f"kwargs_json sets {', '.join(map(repr, refused))}, which this host does not pass to environments: "
            f"its operator allows constructor arguments by name (--allow-kwarg NAME; allowed now: "
            f"{', '.join(sorted(allowed)) or 'none'})",
        )
    return kwargs


def _creation_failure(env_id: str, kwargs: dict, e: Exception) -> RpcFailure:
    what = f"could not make {env_id!r} with kwargs {json.dumps(kwargs)}: {_describe(e)}"
    if isinstance(e, gymnasium.error.DependencyNotInstalled):
        return _precondition(f"{what} (this host lacks a package the environment needs; for MuJoCo: pip install 'maxent-client[mujoco]')")
    if isinstance(e, (TypeError, ValueError, KeyError, gymnasium.error.Error)):
        return _invalid(what)
    return RpcFailure(grpc.StatusCode.INTERNAL, what)


# --- sessions --------------------------------------------------------------------------------


class Session:
    """K copies of one environment behind a vector env, and where they stand.

    ``state`` is "created" (not reset yet), "ready" (steppable) or "broken" (the environment
    raised: it must be reset before it steps again). One call at a time works on a session
    (``lock``); calls on other sessions run alongside.
    """

    def __init__(self, session_id, env_id, make_id, num_envs, seed, render, vector_mode, kwargs):
        self.id = session_id
        self.env_id = env_id  # as registered
        self.make_id = make_id  # as the client named it (module prefix kept, for workers)
        self.num_envs = num_envs
        self.seed = seed
        self.render = render
        self.vector_mode = vector_mode
        self.kwargs = kwargs
        self.lock = threading.Lock()
        self.state = "created"
        self.broken_by = ""
        self.rebuilds = 0  # times the copies were made anew after an error
        self.needs_seeds = True  # no reset since the copies were made
        self.vec = None
        self.obs_codec = None
        self.act_codec = None
        self.max_episode_steps = 0
        self.last_used = time.monotonic()

    # The copies: a probe env checks the id, kwargs and spaces before K copies are made.
    def build(self) -> None:
        factory = functools.partial(make_env, self.make_id, self.render, self.kwargs)
        try:
            probe = factory()
        except Exception as e:
            raise _creation_failure(self.make_id, self.kwargs, e) from e
        try:
            self.obs_codec = codec_for(probe.observation_space, "observation")
            self.act_codec = codec_for(probe.action_space, "action")
        except UnsupportedSpace as e:
            probe.close()
            raise _invalid(f"{self.make_id}: {e}") from e
        spec = probe.spec
        self.max_episode_steps = int(spec.max_episode_steps or 0) if spec is not None else 0
        if self.vector_mode == "sync":
            fns = [lambda: probe] + [factory] * (self.num_envs - 1)
        else:
            probe.close()
            fns = [factory] * self.num_envs
        self.vec = self._vector_env(fns)

    def _vector_env(self, fns):
        try:
            if self.vector_mode == "sync":
                return SyncVectorEnv(fns, copy=False, autoreset_mode=AutoresetMode.SAME_STEP)
            return AsyncVectorEnv(
                fns, copy=False, context=worker_context(), autoreset_mode=AutoresetMode.SAME_STEP
            )
        except Exception as e:
            raise _creation_failure(self.make_id, self.kwargs, e) from e

    def rebuild(self) -> None:
        """Makes the K copies anew, after an environment raised.

        An environment that raised is in no known state, and neither are Gymnasium's wrappers
        around it (PassiveEnvChecker cannot step after its first reset raised; AsyncVectorEnv
        shuts a failed worker down), so the Reset after an error starts from fresh copies.
        """
        factory = functools.partial(make_env, self.make_id, self.render, self.kwargs)
        fresh = self._vector_env([factory] * self.num_envs)
        self.close()
        self.vec = fresh
        self.rebuilds += 1
        self.needs_seeds = True

    def default_seeds(self) -> Optional[List[int]]:
        """Seeds for a Reset that names none.

        The first Reset of the copies seeds copy i with ``seed + i``; later ones continue each
        copy's own stream (None). Copies made anew after an error get seeds drawn from
        ``SeedSequence([seed, rebuilds])``: reproducible, and not a repeat of the first episodes.
        """
        if not self.needs_seeds:
            return None
        if self.rebuilds == 0:
            return [self.seed + i for i in range(self.num_envs)]
        seq = np.random.SeedSequence([self.seed, self.rebuilds])
        return [int(x) for x in seq.generate_state(self.num_envs, dtype=np.uint64)]

    def mark_broken(self, where: str, e: BaseException) -> RpcFailure:
        self.state = "broken"
        self.broken_by = f"{where}: {_describe(e)}"
        log.warning("session %s (%s) broken in %s", self.id, self.env_id, self.broken_by)
        return RpcFailure(
            grpc.StatusCode.INTERNAL,
            f"the environment {self.env_id!r} raised in {self.broken_by}; session {self.id} "
            f"must be reset (Reset) or closed before it steps again",
        )

    def close(self) -> None:
        if self.vec is None:
            return
        vec, self.vec = self.vec, None
        try:
            if isinstance(vec, AsyncVectorEnv):
                vec.close(terminate=self.state == "broken")
            else:
                vec.close()
        except Exception as e:
            log.warning("closing session %s: %s", self.id, _describe(e))


class EnvHost(env_pb2_grpc.EnvServiceServicer):
    """The EnvService: sessions by id, each a vector env of K copies."""

    def __init__(self, vector_mode: str = "sync", max_envs: int = 256, max_sessions: int = 32,
                 allow_modules=(), allow_kwargs=(), session_idle_s: float = 3600.0):
        require_host_packages()
        if vector_mode not in ("sync", "async"):
            raise ValueError(f"vector_mode must be 'sync' or 'async', not {vector_mode!r}")
        if max_envs < 1 or max_sessions < 1:
            raise ValueError("max_envs and max_sessions must be at least 1")
        self.vector_mode = vector_mode
        self.max_envs = max_envs
        self.max_sessions = max_sessions
        self.allow_modules = frozenset(allow_modules)
        self.allow_kwargs = frozenset(allow_kwargs)
        self.session_idle_s = session_idle_s
        self._sessions: Dict[str, Session] = {}
        self._lock = threading.Lock()
        self._creating = 0  # sessions being built, counted against max_sessions
        self.description = (
            f"gymnasium {gymnasium.__version__} (python {platform.python_version()}), "
            f"{vector_mode} vector env"
        )

    def _session(self, session_id: str) -> Session:
        with self._lock:
            s = self._sessions.get(session_id)
            if s is not None:
                s.last_used = time.monotonic()
        if s is None:
            raise RpcFailure(
                grpc.StatusCode.NOT_FOUND,
                f"no session {session_id!r} on this host (closed, or never created here)",
            )
        return s

    @_rpc
    def CreateSession(self, request):
        if request.num_envs < 1:
            raise _invalid("num_envs must be at least 1")
        if request.num_envs > self.max_envs:
            raise RpcFailure(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"num_envs {request.num_envs} is more than this host's limit of {self.max_envs} copies per session (--max-envs)",
            )
        kwargs = _parse_kwargs(request.kwargs_json, self.allow_kwargs)
        with self._lock:
            if len(self._sessions) + self._creating >= self.max_sessions:
                raise RpcFailure(
                    grpc.StatusCode.RESOURCE_EXHAUSTED,
                    f"this host has {len(self._sessions) + self._creating} sessions, its limit (--max-sessions "
                    f"{self.max_sessions}): close one (CloseSession), or wait for idle ones to expire "
                    f"(--session-idle-s {self.session_idle_s:g})",
                )
            self._creating += 1
        try:
            return self._create(request, kwargs)
        finally:
            with self._lock:
                self._creating -= 1

    def _create(self, request, kwargs):
        spec = resolve_env_id(request.env_id, self.allow_modules)
        s = Session(
            session_id=uuid.uuid4().hex,
            env_id=spec.id,
            make_id=request.env_id,
            num_envs=int(request.num_envs),
            seed=int(request.seed),
            render=bool(request.render),
            vector_mode=self.vector_mode,
            kwargs=kwargs,
        )
        s.build()
        with self._lock:
            self._sessions[s.id] = s
        log.info("session %s: %d x %s %s (%s)", s.id, s.num_envs, s.env_id, json.dumps(kwargs), self.vector_mode)
        return env_pb2.EnvSessionSpec(
            session_id=s.id,
            env_id=s.env_id,
            num_envs=s.num_envs,
            observation_space=s.obs_codec.to_proto(),
            action_space=s.act_codec.to_proto(),
            max_episode_steps=s.max_episode_steps,
            host=self.description,
        )

    @_rpc
    def Reset(self, request):
        s = self._session(request.session_id)
        k = s.num_envs
        if len(request.seeds) not in (0, k):  # before any conversion: the list may be huge
            raise _invalid(f"{len(request.seeds)} seeds for {k} copies: give one per copy, or none")
        seeds: Optional[List[int]] = [int(x) for x in request.seeds]
        with s.lock:
            if s.vec is None:
                raise RpcFailure(grpc.StatusCode.NOT_FOUND, f"session {s.id} is closed")
            if s.state == "broken":
                s.rebuild()
            try:
                obs, _ = s.vec.reset(seed=seeds or s.default_seeds())
            except Exception as e:
                raise s.mark_broken("reset", e) from e
            s.needs_seeds = False
            s.state = "ready"
            return env_pb2.EnvResetResponse(obs=s.obs_codec.encode_batch(obs, k).tobytes())

    @_rpc
    def Step(self, request):
        return self._step(request)

    def StepStream(self, request_iterator, context):
        """Step over one stream: a response per request, in order; an error ends the stream."""
        steps = 0
        try:
            for request in request_iterator:
                yield self._step(request)
                steps += 1
        except RpcFailure as f:
            log.warning("StepStream (after %d steps): %s: %s", steps, f.code.name, f.message)
            context.abort(f.code, _clip(f.message))
        except Exception as e:  # a bug in the host itself: say so, keep serving
            if isinstance(e, grpc.RpcError) or not context.is_active():
                return  # the client went away mid-stream: nothing to answer
            log.exception("StepStream failed")
            context.abort(grpc.StatusCode.INTERNAL, _clip(f"env host error in StepStream: {_describe(e)}"))

    def _step(self, request):
        s = self._session(request.session_id)
        k = s.num_envs
        with s.lock:
            if s.state != "ready":
                if s.state == "created":
                    raise _precondition(f"session {s.id} has not been reset: call Reset before Step")
                if s.vec is None:
                    raise RpcFailure(grpc.StatusCode.NOT_FOUND, f"session {s.id} is closed")
                raise _precondition(
                    f"session {s.id} must be reset before it steps again: the environment "
                    f"raised in {s.broken_by}"
                )
            try:
                actions = s.act_codec.decode_actions(request.actions, k)
            except ActionError as e:
                raise _invalid(f"{s.env_id}: {e}") from e
            try:
                obs, rewards, terminated, truncated, infos = s.vec.step(actions)
            except Exception as e:
                raise s.mark_broken("step", e) from e
            obs32 = s.obs_codec.encode_batch(obs, k)
            terminated = np.asarray(terminated, dtype=np.bool_)
            truncated = np.asarray(truncated, dtype=np.bool_)
            ended = terminated | truncated
            final = b""
            if ended.any():
                # Same-step autoreset: obs rows of ended copies already start the next episode;
                # the last observation of the one that ended is in infos["final_obs"][i].
                last = infos["final_obs"]
                final_obs = obs32.copy()
                for i in np.flatnonzero(ended):
                    final_obs[i] = s.obs_codec.encode_one(last[i])
                final = final_obs.tobytes()
            return env_pb2.EnvStepResponse(
                obs=obs32.tobytes(),
                rewards=np.asarray(rewards, dtype="<f4").tobytes(),
                terminated=terminated.tobytes(),
                truncated=truncated.tobytes(),
                final_obs=final,
            )

    @_rpc
    def Render(self, request):
        s = self._session(request.session_id)
        if not s.render:
            raise _precondition(f"session {s.id} was created without render = true: it cannot render")
        if request.index >= s.num_envs:
            raise _invalid(f"index {request.index} is out of range: the session has {s.num_envs} copies")
        with s.lock:
            if s.state == "created":
                raise _precondition(f"session {s.id} has not been reset: call Reset before Render")
            if s.vec is None:
                raise RpcFailure(grpc.StatusCode.NOT_FOUND, f"session {s.id} is closed")
            try:
                if isinstance(s.vec, SyncVectorEnv):
                    frame = s.vec.envs[request.index].render()
                else:
                    frame = s.vec.call("render")[request.index]
            except Exception as e:
                raise RpcFailure(grpc.StatusCode.INTERNAL, f"{s.env_id} raised in render: {_describe(e)}") from e
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] not in (3, 4):
            raise RpcFailure(
                grpc.StatusCode.INTERNAL,
                f"{s.env_id}'s render gave an array of shape {frame.shape}, not height x width x 3",
            )
        rgb = np.ascontiguousarray(frame[:, :, :3], dtype=np.uint8)
        return env_pb2.EnvFrame(width=rgb.shape[1], height=rgb.shape[0], rgb=rgb.tobytes())

    @_rpc
    def CloseSession(self, request):
        with self._lock:
            s = self._sessions.pop(request.session_id, None)
        if s is not None:
            with s.lock:
                s.close()
            log.info("session %s closed", s.id)
        return env_pb2.CloseSessionResponse()

    def close_all(self) -> None:
        with self._lock:
            sessions, self._sessions = list(self._sessions.values()), {}
        for s in sessions:
            with s.lock:
                s.close()

    def expire_idle(self, now: Optional[float] = None) -> int:
        """Closes the sessions no call has touched for ``session_idle_s``; how many it closed."""
        now = time.monotonic() if now is None else now
        with self._lock:
            idle = [s for s in self._sessions.values() if now - s.last_used > self.session_idle_s]
            for s in idle:
                del self._sessions[s.id]
        for s in idle:
            with s.lock:
                s.close()
            log.info("session %s (%s) closed after %.0f s idle", s.id, s.env_id, now - s.last_used)
        return len(idle)


# --- the local step channel -------------------------------------------------------------------


def _read_exact(conn, n: int, spin_s: float = 0.0) -> Optional[bytes]:
    """``n`` bytes from ``conn``, or None if it closed before the first of them.

    With ``spin_s`` it first polls without blocking (yielding the core between polls) for up to
    that long: waking a blocked thread costs more than a step of a few MuJoCo copies (numbers in
    docs/ARCHITECTURE.md); one that yields gives the core away when another process needs it.
    """
    buf = bytearray()
    if spin_s > 0:
        give_up = time.perf_counter() + spin_s
        while True:
            try:
                chunk = conn.recv(n, socket.MSG_DONTWAIT)
            except BlockingIOError:
                if time.perf_counter() >= give_up:
                    break
                os.sched_yield()
                continue
            if not chunk:
                return None
            buf += chunk
            break
    while len(buf) < n:
        chunk = conn.recv(n - len(buf))
        if not chunk:
            if buf:
                raise ConnectionError(f"the connection closed inside a frame ({len(buf)} of {n} bytes)")
            return None
        buf += chunk
    return bytes(buf)


class StepSocket:
    """Steps sessions over a Unix socket (``EnvStepReply`` in env.proto): for a client on this
    machine, the same step as ``Step`` without gRPC's per-call cost. A thread per connection."""

    def __init__(self, env_host: "EnvHost", path: str, spin_us: int = 2000):
        self.env_host = env_host
        self.path = path
        self.spin_s = max(0, spin_us) / 1e6
        if os.path.exists(path):
            os.unlink(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(path)
        os.chmod(path, 0o600)
        self.sock.listen(64)
        self._stopped = False
        self._lock = threading.Lock()
        self._conns: Dict[socket.socket, threading.Thread] = {}
        self._acceptor = threading.Thread(target=self._accept, name="step-socket", daemon=True)
        self._acceptor.start()

    def _accept(self) -> None:
        while not self._stopped:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return  # closed by stop()
            t = threading.Thread(target=self._serve, args=(conn,), name="step-conn", daemon=True)
            with self._lock:
                if self._stopped:
                    conn.close()
                    return
                self._conns[conn] = t
            t.start()

    def _serve(self, conn) -> None:
        try:
            self._serve_conn(conn)
        finally:
            with self._lock:
                self._conns.pop(conn, None)

    def _serve_conn(self, conn) -> None:
        steps = 0
        with conn:
            try:
                while True:
                    head = _read_exact(conn, 4, self.spin_s)
                    if head is None:
                        return
                    n = int.from_bytes(head, "little")
                    if n > MAX_MESSAGE_BYTES:
                        log.warning("step socket: a frame of %d bytes is over the limit; closing", n)
                        return
                    body = _read_exact(conn, n) or b""
                    reply = self._reply(body)
                    out = reply.SerializeToString()
                    conn.sendall(len(out).to_bytes(4, "little") + out)
                    steps += 1
            except (ConnectionError, OSError) as e:
                log.info("step socket: connection ended after %d steps (%s)", steps, _describe(e))

    def _reply(self, body: bytes):
        try:
            request = env_pb2.EnvStepRequest.FromString(body)
        except Exception as e:
            return env_pb2.EnvStepReply(code=grpc.StatusCode.INVALID_ARGUMENT.value[0],
                                        message=f"not an EnvStepRequest: {_describe(e)}")
        try:
            return env_pb2.EnvStepReply(response=self.env_host._step(request))
        except RpcFailure as f:
            log.warning("step socket: %s: %s", f.code.name, f.message)
            return env_pb2.EnvStepReply(code=f.code.value[0], message=_clip(f.message))
        except Exception as e:  # a bug in the host itself: say so, keep serving
            log.exception("step socket: step failed")
            return env_pb2.EnvStepReply(code=grpc.StatusCode.INTERNAL.value[0],
                                        message=_clip(f"env host error in Step: {_describe(e)}"))

    def stop(self, wait_s: float = 2.0) -> None:
        """Stops accepting, ends every connection (its reader sees end-of-file after the step
        in hand) and waits up to ``wait_s`` for their threads: none is left mid-step holding a
        session's lock while the host closes the sessions and exits."""
        with self._lock:
            self._stopped = True
            conns = dict(self._conns)
        try:
            self.sock.shutdown(socket.SHUT_RDWR)  # wakes the accept() in the other thread
        except OSError:
            pass
        self.sock.close()
        for conn in conns:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        deadline = time.monotonic() + wait_s
        for t in [self._acceptor, *conns.values()]:
            t.join(max(0.0, deadline - time.monotonic()))
        try:
            os.unlink(self.path)
        except OSError:
            pass


# --- the server ------------------------------------------------------------------------------


class HostServer:
    """A running host: the gRPC server, its EnvService, health and reflection.

    ``token``: every call but health's must carry it (checked before the handler, see
    :mod:`maxent_client.security`). ``tls``: ``(cert_pem_path, key_pem_path)`` to serve TLS.
    Listening beyond loopback without a token is refused unless ``insecure``. The limits and
    allow-lists are :class:`EnvHost`'s.
    """

    def __init__(self, listen: str, vector_mode: str = "sync", workers: int = 64, max_envs: int = 256,
                 step_socket: Optional[str] = None, spin_us: int = 2000, token: Optional[str] = None,
                 tls=None, insecure: bool = False, allow_modules=(), allow_kwargs=(),
                 max_sessions: int = 32, session_idle_s: float = 3600.0,
                 max_request_bytes: int = DEFAULT_MAX_REQUEST_BYTES):
        host, sep, port = listen.rpartition(":")
        if not sep or not port.isdigit():
            raise ValueError(f"--listen wants HOST:PORT (port 0 picks a free one), not {listen!r}")
        if token is None and not insecure and not security.is_loopback(host):
            raise ValueError(
                f"refusing to listen on {listen} without a token: anyone who reaches it could run "
                f"environments here. Give one (--auth-token-file FILE or {security.TOKEN_ENV}; make it with "
                "`maxent token new`), listen on 127.0.0.1, or say --insecure"
            )
        if token is not None:
            token = security.check_token(token)
        self.env_host = EnvHost(vector_mode, max_envs, max_sessions, allow_modules, allow_kwargs, session_idle_s)
        self.step_socket_path = step_socket
        self.spin_us = spin_us
        self.step_socket: Optional[StepSocket] = None
        self._stop_reaper = threading.Event()
        self._reaper: Optional[threading.Thread] = None
        self.server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="env-host"),
            interceptors=[security.BearerAuth(token)] if token is not None else [],
            options=[
                ("grpc.max_receive_message_length", int(max_request_bytes)),
                ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
                ("grpc.so_reuseport", 0),
                # Each open stream holds a handler thread: no more of them than threads.
                ("grpc.max_concurrent_streams", max(1, workers)),
            ],
            maximum_concurrent_rpcs=max(1, 4 * workers),
        )
        env_pb2_grpc.add_EnvServiceServicer_to_server(self.env_host, self.server)
        self.health = health.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        reflection.enable_server_reflection(
            (
                env_pb2.DESCRIPTOR.services_by_name["EnvService"].full_name,
                health_pb2.DESCRIPTOR.services_by_name["Health"].full_name,
                reflection.SERVICE_NAME,
            ),
            self.server,
        )
        try:
            if tls is not None:
                cert, key = tls
                with open(cert, "rb") as c, open(key, "rb") as k:
                    creds = grpc.ssl_server_credentials([(k.read(), c.read())])
                bound = self.server.add_secure_port(listen, creds)
            else:
                bound = self.server.add_insecure_port(listen)
        except RuntimeError as e:
            raise OSError(f"cannot listen on {listen}: {e}") from e
        if bound == 0:
            raise OSError(f"cannot listen on {listen}")
        self.address = f"{host}:{bound}"

    def _reap(self) -> None:
        every = min(60.0, max(0.05, self.env_host.session_idle_s / 4))
        while not self._stop_reaper.wait(every):
            self.env_host.expire_idle()

    def start(self) -> "HostServer":
        self.server.start()
        if self.step_socket_path:
            self.step_socket = StepSocket(self.env_host, self.step_socket_path, self.spin_us)
        self._reaper = threading.Thread(target=self._reap, name="session-reaper", daemon=True)
        self._reaper.start()
        for name in ("", SERVICE_NAME):
            self.health.set(name, health_pb2.HealthCheckResponse.SERVING)
        return self

    def stop(self, grace_s: float = 2.0) -> None:
        """NOT_SERVING, then the calls in flight finish (up to ``grace_s``), then sessions close."""
        self.health.enter_graceful_shutdown()
        self._stop_reaper.set()
        if self._reaper is not None:
            self._reaper.join(5.0)
        if self.step_socket is not None:
            self.step_socket.stop()
        self.server.stop(grace_s).wait()
        self.env_host.close_all()


def _parse_args(argv):
    p = argparse.ArgumentParser(
        prog="python -m maxent_client.env_host",
        description="Serve Gymnasium environments over maxent's EnvService (gRPC).",
    )
    p.add_argument("--listen", default="127.0.0.1:0", help="HOST:PORT to serve on (port 0: a free port); default %(default)s")
    p.add_argument("--vector", choices=("sync", "async"), default="sync",
                   help="gymnasium.vector SyncVectorEnv (one process) or AsyncVectorEnv (a worker process per copy); default %(default)s")
    p.add_argument("--workers", type=int, default=64,
                   help="gRPC handler threads: calls served at once, each open StepStream holding one; default %(default)s")
    p.add_argument("--max-envs", type=int, default=256, help="most copies one session may ask for; default %(default)s")
    p.add_argument("--max-sessions", type=int, default=32,
                   help="most sessions open at once (RESOURCE_EXHAUSTED past it); default %(default)s")
    p.add_argument("--session-idle-s", type=float, default=3600.0,
                   help="close a session no call has touched for this long; default %(default)s")
    p.add_argument("--max-request-bytes", type=int, default=DEFAULT_MAX_REQUEST_BYTES,
                   help="largest request message accepted (answers may be larger); default %(default)s")
    p.add_argument("--allow-module", action="append", default=[], metavar="NAME",
                   help="a module that 'NAME:EnvId' ids may import to register their envs (repeatable); "
                        "ids naming any other module are refused with PERMISSION_DENIED. Default: none")
    p.add_argument("--allow-kwarg", action="append", default=[], metavar="NAME",
                   help="a constructor keyword argument clients may pass in kwargs_json (repeatable; '*' allows "
                        "any: only for a host whose every client you trust, since kwargs such as MuJoCo's xml_file "
                        "name files). Default: none")
    p.add_argument("--auth-token-file", metavar="FILE",
                   help=f"require 'authorization: Bearer TOKEN' on every call but health's, TOKEN read from FILE "
                        f"(else from {security.TOKEN_ENV} when set). At least {security.MIN_TOKEN_LEN} characters: "
                        "`maxent token new` makes one")
    p.add_argument("--tls-cert", metavar="PEM", help="serve TLS with this certificate chain (with --tls-key)")
    p.add_argument("--tls-key", metavar="PEM", help="the private key of --tls-cert")
    p.add_argument("--insecure", action="store_true",
                   help="allow listening beyond loopback without a token (anyone who reaches the port can run envs)")
    p.add_argument("--step-socket", metavar="PATH",
                   help="also step sessions over a Unix socket at PATH (the local step channel of env.proto; "
                        "for a client on this machine, e.g. the maxent process that started this host)")
    p.add_argument("--spin-us", type=int, default=2000,
                   help="on the step socket, poll (yielding the core) this long for the next request before "
                        "blocking: a woken thread costs more than a yielding one; 0 = always block; default %(default)s")
    p.add_argument("--log-level", default="INFO", help="stderr log level; default %(default)s")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = _parse_args(argv)
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, args.log_level.upper(), logging.INFO),
        format="[env_host %(process)d] %(levelname)s %(message)s",
    )
    if _MISSING is not None:
        print(f"error: {INSTALL_HINT}\n(import failed: {_MISSING})", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, frame: stop.set())
    try:
        if (args.tls_cert is None) != (args.tls_key is None):
            raise ValueError("--tls-cert and --tls-key go together")
        token = security.load_token(args.auth_token_file)
        host = HostServer(
            args.listen, args.vector, args.workers, args.max_envs, args.step_socket, args.spin_us,
            token=token, tls=(args.tls_cert, args.tls_key) if args.tls_cert else None, insecure=args.insecure,
            allow_modules=args.allow_module, allow_kwargs=args.allow_kwarg, max_sessions=args.max_sessions,
            session_idle_s=args.session_idle_s, max_request_bytes=args.max_request_bytes,
        ).start()
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    ready = {"listening": host.address, "pid": os.getpid()}
    if host.step_socket is not None:
        ready["step_socket"] = host.step_socket.path
    sys.stdout.write(json.dumps(ready) + "\n")
    sys.stdout.flush()
    # That line is the only thing on stdout: whatever prints later (an environment, MuJoCo's C
    # code) lands on stderr, and a supervisor that stops reading stdout can never block us.
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    log.info("serving %s on %s (%s; %s, %s; modules allowed: %s)", SERVICE_NAME, host.address,
             host.env_host.description, "token required" if token else "no token",
             "TLS" if args.tls_cert else "plain TCP", ", ".join(args.allow_module) or "none")
    while not stop.wait(3600):
        pass
    log.info("stopping: closing %d session(s)", len(host.env_host._sessions))
    host.stop()
    return 0


if __name__ == "__main__":
    # Run the importable module's main, not this __main__ copy's: AsyncVectorEnv's workers must
    # unpickle make_env by reference to maxent_client.env_host (cloudpickle copies functions of
    # __main__ by value, their module globals with them).
    from maxent_client.env_host import main as _main

    sys.exit(_main())
