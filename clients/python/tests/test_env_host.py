"""Tests of the env host (maxent_client.env_host): EnvService over real Gymnasium envs.

    cd clients/python && .venv/bin/python -m unittest discover -s tests -v

Most tests talk to one host started in-process on 127.0.0.1:0; the CLI tests start
``python -m maxent_client.env_host`` as a real process. Every trajectory is checked against
"twins": plain ``gymnasium.make`` envs stepped with the same actions and reset the way
same-step autoreset does, so obs, rewards, flags and final observations must match exactly.
"""

import json
import logging
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import time
import unittest

import grpc
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

import gymnasium  # noqa: E402
from grpc_health.v1 import health_pb2, health_pb2_grpc  # noqa: E402
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc  # noqa: E402

from maxent_client._proto.maxent.v1 import env_pb2, env_pb2_grpc  # noqa: E402
from maxent_client.env_host import HostServer  # noqa: E402

# The in-process host logs every refused request at WARNING: keep the test output readable.
logging.getLogger("maxent_client.env_host").setLevel(logging.ERROR)

COUNTDOWN = "maxent_test_envs:MaxentTestCountdown-v0"
RAISING = "maxent_test_envs:MaxentTestRaising-v0"
F32 = np.dtype("<f4")
# The test hosts' allow-lists (the tests' own env module, one missing module, two kwargs) and a
# session cap above what a test class opens before its cleanups run.
TEST_HOST = dict(max_sessions=1000, allow_modules=["maxent_test_envs", "no_such_module_xyz"],
                 allow_kwargs=["g", "no_such_kwarg"])


def f32(data: bytes, k: int) -> np.ndarray:
    return np.frombuffer(data, dtype=F32).reshape(k, -1)


def flags(data: bytes) -> np.ndarray:
    return np.frombuffer(data, dtype=np.uint8)


class Twins:
    """K plain gymnasium envs stepped like the host's copies (same-step autoreset)."""

    def __init__(self, env_id, seeds, **kwargs):
        self.envs = [gymnasium.make(env_id, **kwargs) for _ in seeds]
        self.obs = np.stack([np.asarray(e.reset(seed=s)[0], F32).ravel() for e, s in zip(self.envs, seeds)])

    def step(self, actions):
        obs, final, rew, term, trunc = [], [], [], [], []
        for env, a in zip(self.envs, actions):
            o, r, te, tr, _ = env.step(a)
            final.append(np.asarray(o, F32).ravel())
            if te or tr:
                o, _ = env.reset()
            obs.append(np.asarray(o, F32).ravel())
            rew.append(r)
            term.append(te)
            trunc.append(tr)
        return (np.stack(obs), np.stack(final), np.asarray(rew, F32),
                np.asarray(term, np.uint8), np.asarray(trunc, np.uint8))

    def close(self):
        for e in self.envs:
            e.close()


class HostTestCase(unittest.TestCase):
    """One in-process host for the class; helpers to make sessions and check errors."""

    vector_mode = "sync"

    @classmethod
    def setUpClass(cls):
        cls.host = HostServer("127.0.0.1:0", vector_mode=cls.vector_mode, **TEST_HOST).start()
        cls.channel = grpc.insecure_channel(cls.host.address)
        cls.env = env_pb2_grpc.EnvServiceStub(cls.channel)
        cls.health = health_pb2_grpc.HealthStub(cls.channel)

    @classmethod
    def tearDownClass(cls):
        cls.channel.close()
        cls.host.stop(grace_s=0.5)

    def create(self, env_id, k, seed=0, kwargs="", render=False):
        spec = self.env.CreateSession(env_pb2.CreateSessionRequest(
            env_id=env_id, num_envs=k, seed=seed, kwargs_json=kwargs, render=render), timeout=60)
        self.addCleanup(self.env.CloseSession, env_pb2.CloseSessionRequest(session_id=spec.session_id))
        return spec

    def reset(self, spec, seeds=()):
        r = self.env.Reset(env_pb2.EnvResetRequest(session_id=spec.session_id, seeds=list(seeds)), timeout=60)
        return f32(r.obs, spec.num_envs)

    def step(self, spec, actions):
        a = np.asarray(actions, dtype=F32)
        return self.env.Step(env_pb2.EnvStepRequest(session_id=spec.session_id, actions=a.tobytes()), timeout=60)

    def assertStatus(self, code, call, *needles):
        """``call()`` fails with ``code`` and a message holding every needle; the host still serves."""
        with self.assertRaises(grpc.RpcError) as cm:
            call()
        err = cm.exception
        self.assertEqual(err.code(), code, err.details())
        for n in needles:
            self.assertIn(n, err.details())
        self.assertStillServing()
        return err.details()

    def assertStillServing(self):
        r = self.health.Check(health_pb2.HealthCheckRequest(service="maxent.v1.EnvService"), timeout=10)
        self.assertEqual(r.status, health_pb2.HealthCheckResponse.SERVING)
        spec = self.create(COUNTDOWN, 1)
        self.reset(spec)
        self.step(spec, [1])

    def run_against_twins(self, spec, env_id, seeds, steps, pick_actions):
        """Steps the session and the twins together; returns the steps where a copy ended."""
        k = len(seeds)
        twins = Twins(env_id, seeds)
        self.addCleanup(twins.close)
        np.testing.assert_array_equal(self.reset(spec, seeds), twins.obs)
        endings = []
        for t in range(1, steps + 1):
            wire, plain = pick_actions(t)
            r = self.step(spec, wire)
            obs, final, rew, term, trunc = twins.step(plain)
            np.testing.assert_array_equal(f32(r.obs, k), obs, err_msg=f"obs at step {t}")
            np.testing.assert_array_equal(np.frombuffer(r.rewards, F32), rew, err_msg=f"rewards at step {t}")
            np.testing.assert_array_equal(flags(r.terminated), term, err_msg=f"terminated at step {t}")
            np.testing.assert_array_equal(flags(r.truncated), trunc, err_msg=f"truncated at step {t}")
            ended = (term | trunc).astype(bool)
            if ended.any():
                # final_obs: the episode's last observation where it ended, obs elsewhere.
                np.testing.assert_array_equal(f32(r.final_obs, k), np.where(ended[:, None], final, obs),
                                              err_msg=f"final_obs at step {t}")
                endings.append((t, np.flatnonzero(ended).tolist()))
            else:
                self.assertEqual(r.final_obs, b"", f"final_obs at step {t} with no episode ended")
        return endings


class TrajectoryTest(HostTestCase):
    def test_pendulum_reset_matches_gymnasium(self):
        spec = self.create("Pendulum-v1", 3)
        self.assertEqual((spec.env_id, spec.num_envs, spec.max_episode_steps), ("Pendulum-v1", 3, 200))
        self.assertEqual(list(spec.observation_space.box.low), [-1, -1, -8])
        self.assertEqual(list(spec.action_space.box.high), [2])
        self.assertIn("gymnasium", spec.host)
        obs = self.reset(spec, [5, 6, 7])
        for i, s in enumerate([5, 6, 7]):
            np.testing.assert_array_equal(obs[i], gymnasium.make("Pendulum-v1").reset(seed=s)[0])

    def test_first_reset_without_seeds_seeds_copy_i_with_seed_plus_i(self):
        spec = self.create("Pendulum-v1", 3, seed=40)
        obs = self.reset(spec)
        for i in range(3):
            np.testing.assert_array_equal(obs[i], gymnasium.make("Pendulum-v1").reset(seed=40 + i)[0])
        # A later reset without seeds continues each copy's own stream (no repeat of seed + i).
        self.assertFalse(np.array_equal(self.reset(spec), obs))

    def test_pendulum_truncates_at_200_with_final_obs(self):
        seeds = [1, 2, 3]
        spec = self.create("Pendulum-v1", 3)
        rng = np.random.default_rng(0)

        def actions(t):
            a = rng.uniform(-2, 2, size=(3, 1)).astype(F32)
            return a, list(a)

        endings = self.run_against_twins(spec, "Pendulum-v1", seeds, 201, actions)
        # All three copies hit the time limit on step 200 together: truncated, not terminated.
        self.assertEqual(endings, [(200, [0, 1, 2])])

    def test_cartpole_terminates_with_final_obs(self):
        spec = self.create("CartPole-v1", 3)
        self.assertEqual(spec.action_space.WhichOneof("kind"), "discrete")
        self.assertEqual(spec.action_space.discrete.n, 2)
        self.assertEqual(len(spec.observation_space.box.low), 4)
        self.assertEqual(spec.max_episode_steps, 500)
        rng = np.random.default_rng(1)

        def actions(t):  # mostly pushing right, so episodes end within a few dozen steps
            a = (rng.uniform(size=3) < 0.8).astype(np.int64)
            return a.astype(F32), list(a)

        endings = self.run_against_twins(spec, "CartPole-v1", [0, 1, 2], 120, actions)
        self.assertGreaterEqual(len(endings), 3)

    def test_several_copies_end_on_the_same_step(self):
        spec = self.create(COUNTDOWN, 4)
        self.assertEqual(spec.env_id, "MaxentTestCountdown-v0")  # the module prefix removed
        self.assertEqual(spec.max_episode_steps, 0)
        endings = self.run_against_twins(spec, COUNTDOWN, [0, 1, 2, 3], 12,
                                         lambda t: (np.zeros(4, F32), [0] * 4))
        self.assertEqual(endings, [(3, [0, 3]), (4, [1]), (5, [2]), (6, [0, 3]), (8, [1]),
                                   (9, [0, 3]), (10, [2]), (12, [0, 1, 3])])

    def test_render(self):
        spec = self.create(COUNTDOWN, 2, render=True)
        self.reset(spec)
        self.step(spec, [0, 0])
        frame = self.env.Render(env_pb2.EnvRenderRequest(session_id=spec.session_id, index=1))
        self.assertEqual((frame.height, frame.width), (4, 6))
        rgb = np.frombuffer(frame.rgb, np.uint8).reshape(4, 6, 3)
        self.assertEqual(rgb[0, 0].tolist(), [1, 2, 3])
        self.assertEqual(rgb[1, 1].tolist(), [1, 0, 0])


class ErrorTest(HostTestCase):
    INVALID = grpc.StatusCode.INVALID_ARGUMENT

    def test_unknown_env_id(self):
        msg = self.assertStatus(self.INVALID, lambda: self.create("Pendulm-v1", 1), "Pendulm-v1", "Pendulum-v1")
        self.assertIn("unknown env id", msg)
        self.assertStatus(self.INVALID, lambda: self.create("no_such_module_xyz:Foo-v0", 1),
                          "no_such_module_xyz", "could not be imported")
        self.assertStatus(self.INVALID, lambda: self.create("", 1), "env_id")

    def test_only_allowed_modules_are_imported(self):
        # os.path would import fine; the host must refuse before importing anything.
        self.assertStatus(grpc.StatusCode.PERMISSION_DENIED, lambda: self.create("this:Pendulum-v1", 1),
                          "'this'", "--allow-module this")
        self.assertNotIn("this", sys.modules, "the refused module was imported")
        self.assertStatus(grpc.StatusCode.PERMISSION_DENIED, lambda: self.create("os.path:Pendulum-v1", 1),
                          "--allow-module os.path")

    def test_kwargs_must_be_a_json_object(self):
        self.assertStatus(self.INVALID, lambda: self.create("Pendulum-v1", 1, kwargs="[1, 2]"), "JSON object")
        self.assertStatus(self.INVALID, lambda: self.create("Pendulum-v1", 1, kwargs="{g: 9"), "not valid JSON")
        self.assertStatus(self.INVALID, lambda: self.create("Pendulum-v1", 1, kwargs='{"no_such_kwarg": 1}'),
                          "no_such_kwarg")
        self.assertStatus(grpc.StatusCode.PERMISSION_DENIED,
                          lambda: self.create("HalfCheetah-v5", 1, kwargs='{"xml_file": "/etc/passwd"}'),
                          "'xml_file'", "--allow-kwarg")
        spec = self.create("Pendulum-v1", 1, kwargs='{"g": 9.81}')  # a good one works
        self.assertEqual(spec.num_envs, 1)

    def test_only_box_and_discrete_spaces(self):
        self.assertStatus(self.INVALID, lambda: self.create("maxent_test_envs:MaxentTestDictObs-v0", 2),
                          "observation space is Dict", "only Box and Discrete")
        self.assertStatus(self.INVALID, lambda: self.create("maxent_test_envs:MaxentTestTupleAction-v0", 2),
                          "action space is Tuple", "only Box and Discrete")

    def test_bad_num_envs_and_seeds(self):
        self.assertStatus(self.INVALID, lambda: self.create("Pendulum-v1", 0), "num_envs")
        spec = self.create("Pendulum-v1", 2)
        self.assertStatus(self.INVALID, lambda: self.reset(spec, [1, 2, 3]), "3 seeds for 2 copies")

    def test_bad_box_actions(self):
        spec = self.create("Pendulum-v1", 2)
        self.reset(spec, [0, 1])
        self.assertStatus(self.INVALID, lambda: self.step(spec, [0.0, 0.0, 0.0]), "12 bytes", "8 bytes expected")
        self.assertStatus(self.INVALID, lambda: self.step(spec, [0.0, 2.5]), "copy 1", "outside the action space")
        self.assertStatus(self.INVALID, lambda: self.step(spec, [-2.01, 0.0]), "copy 0", "outside")
        self.assertStatus(self.INVALID, lambda: self.step(spec, [np.nan, 0.0]), "copy 0", "not finite")
        self.assertStatus(self.INVALID, lambda: self.step(spec, [0.0, np.inf]), "copy 1", "not finite")
        self.step(spec, [2.0, -2.0])  # the bounds themselves are inside

    def test_bad_discrete_actions(self):
        spec = self.create("CartPole-v1", 2)
        self.reset(spec, [0, 1])
        for bad in ([0, 2], [0, -1], [0.5, 0], [np.nan, 0]):
            self.assertStatus(self.INVALID, lambda: self.step(spec, bad), "Discrete(2)")
        self.step(spec, [1, 0])

    def test_unknown_session(self):
        nf = grpc.StatusCode.NOT_FOUND
        self.assertStatus(nf, lambda: self.env.Step(env_pb2.EnvStepRequest(session_id="nope", actions=b"")), "nope")
        self.assertStatus(nf, lambda: self.env.Reset(env_pb2.EnvResetRequest(session_id="nope")), "nope")
        self.assertStatus(nf, lambda: self.env.Render(env_pb2.EnvRenderRequest(session_id="nope")), "nope")
        self.env.CloseSession(env_pb2.CloseSessionRequest(session_id="nope"))  # not an error

    def test_step_before_reset(self):
        spec = self.create("Pendulum-v1", 2)
        self.assertStatus(grpc.StatusCode.FAILED_PRECONDITION, lambda: self.step(spec, [0, 0]), "Reset")

    def test_exception_in_step_needs_a_reset(self):
        spec = self.create(RAISING, 2)
        self.reset(spec)
        self.step(spec, [0.1, 0.2])
        msg = self.assertStatus(grpc.StatusCode.INTERNAL, lambda: self.step(spec, [0.1, 0.9]),
                                "RuntimeError", "boom", "must be reset")
        self.assertIn(spec.session_id, msg)
        self.assertStatus(grpc.StatusCode.FAILED_PRECONDITION, lambda: self.step(spec, [0.1, 0.2]),
                          "must be reset", "boom")
        self.reset(spec)
        self.step(spec, [0.1, 0.2])  # fine again

    def test_exception_in_reset(self):
        spec = self.create(RAISING, 2)
        self.assertStatus(grpc.StatusCode.INTERNAL, lambda: self.reset(spec, [1, 13]), "ValueError", "unlucky seed 13")
        self.assertStatus(grpc.StatusCode.FAILED_PRECONDITION, lambda: self.step(spec, [0, 0]), "must be reset")
        self.reset(spec, [1, 2])
        self.step(spec, [0, 0])

    def test_render_needs_render_true(self):
        spec = self.create(COUNTDOWN, 2)
        self.reset(spec)
        fp = grpc.StatusCode.FAILED_PRECONDITION
        self.assertStatus(fp, lambda: self.env.Render(env_pb2.EnvRenderRequest(session_id=spec.session_id)), "render")
        spec = self.create(COUNTDOWN, 2, render=True)
        self.assertStatus(fp, lambda: self.env.Render(env_pb2.EnvRenderRequest(session_id=spec.session_id)), "Reset")
        self.reset(spec)
        self.assertStatus(self.INVALID, lambda: self.env.Render(
            env_pb2.EnvRenderRequest(session_id=spec.session_id, index=2)), "index 2")

    def test_close(self):
        spec = self.create(COUNTDOWN, 2)
        self.reset(spec)
        self.env.CloseSession(env_pb2.CloseSessionRequest(session_id=spec.session_id))
        self.assertStatus(grpc.StatusCode.NOT_FOUND, lambda: self.step(spec, [0, 0]), spec.session_id)
        self.env.CloseSession(env_pb2.CloseSessionRequest(session_id=spec.session_id))  # twice is fine


class HealthAndReflectionTest(HostTestCase):
    def test_health_serving(self):
        for name in ("", "maxent.v1.EnvService"):
            r = self.health.Check(health_pb2.HealthCheckRequest(service=name), timeout=10)
            self.assertEqual(r.status, health_pb2.HealthCheckResponse.SERVING, name)

    def test_reflection_lists_and_describes_the_service(self):
        stub = reflection_pb2_grpc.ServerReflectionStub(self.channel)
        reqs = [reflection_pb2.ServerReflectionRequest(list_services=""),
                reflection_pb2.ServerReflectionRequest(file_containing_symbol="maxent.v1.EnvService")]
        listed, described = list(stub.ServerReflectionInfo(iter(reqs), timeout=10))
        names = {s.name for s in listed.list_services_response.service}
        self.assertLessEqual({"maxent.v1.EnvService", "grpc.health.v1.Health"}, names)
        self.assertTrue(described.file_descriptor_response.file_descriptor_proto)


class StreamSteps:
    """Steps over one StepStream per test instead of unary Step: the same answers, the same errors."""

    def step(self, spec, actions):
        a = np.asarray(actions, dtype=F32)
        if getattr(self, "_stream", None) is None:
            q = queue.Queue()
            self._stream = (q, self.env.StepStream(iter(q.get, None), timeout=60))
            self.addCleanup(lambda: self._stream and self._stream[0].put(None))
        q, responses = self._stream
        q.put(env_pb2.EnvStepRequest(session_id=spec.session_id, actions=a.tobytes()))
        try:
            return next(responses)
        except grpc.RpcError:
            self._stream = None  # the error ended the stream; the next step opens another
            raise


class SocketStatus(grpc.RpcError):
    """An error reply on the local step socket, shaped like the RpcError that Step raises."""

    CODES = {c.value[0]: c for c in grpc.StatusCode}

    def __init__(self, reply):
        super().__init__(reply.message)
        self._code, self._details = self.CODES[reply.code], reply.message

    def code(self):
        return self._code

    def details(self):
        return self._details


class SocketSteps:
    """Steps over the host's local step socket (env.proto's EnvStepReply frames)."""

    @classmethod
    def setUpClass(cls):
        cls._dir = tempfile.TemporaryDirectory()
        cls.host = HostServer("127.0.0.1:0", vector_mode=cls.vector_mode,
                              step_socket=os.path.join(cls._dir.name, "step.sock"), spin_us=200, **TEST_HOST).start()
        cls.channel = grpc.insecure_channel(cls.host.address)
        cls.env = env_pb2_grpc.EnvServiceStub(cls.channel)
        cls.health = health_pb2_grpc.HealthStub(cls.channel)
        cls.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        cls.sock.settimeout(60)
        cls.sock.connect(cls.host.step_socket.path)

    @classmethod
    def tearDownClass(cls):
        cls.sock.close()
        super().tearDownClass()
        cls._dir.cleanup()

    @classmethod
    def exchange(cls, body: bytes):
        cls.sock.sendall(len(body).to_bytes(4, "little") + body)
        n = int.from_bytes(cls.recv(4), "little")
        return env_pb2.EnvStepReply.FromString(cls.recv(n))

    @classmethod
    def recv(cls, n):
        buf = b""
        while len(buf) < n:
            chunk = cls.sock.recv(n - len(buf))
            assert chunk, "the host closed the step socket"
            buf += chunk
        return buf

    def step(self, spec, actions):
        a = np.asarray(actions, dtype=F32)
        reply = self.exchange(env_pb2.EnvStepRequest(session_id=spec.session_id, actions=a.tobytes()).SerializeToString())
        if reply.code != 0:
            raise SocketStatus(reply)
        self.assertTrue(reply.HasField("response"))
        return reply.response


class TrajectoryOverStreamTest(StreamSteps, TrajectoryTest):
    pass


class ErrorOverStreamTest(StreamSteps, ErrorTest):
    pass


class TrajectoryOverSocketTest(SocketSteps, TrajectoryTest):
    pass


class ErrorOverSocketTest(SocketSteps, ErrorTest):
    def test_garbage_frame_gets_invalid_argument_and_the_socket_serves_on(self):
        reply = self.exchange(b"\xff\xff\xff")
        self.assertEqual(reply.code, grpc.StatusCode.INVALID_ARGUMENT.value[0])
        self.assertIn("not an EnvStepRequest", reply.message)
        spec = self.create(COUNTDOWN, 1)
        self.reset(spec)
        self.assertEqual(flags(self.step(spec, [1]).terminated).tolist(), [0])


class AsyncVectorTest(HostTestCase):
    """The same contract with ``--vector async`` (a worker process per copy)."""

    vector_mode = "async"

    def assertStillServing(self):
        r = self.health.Check(health_pb2.HealthCheckRequest(service="maxent.v1.EnvService"), timeout=10)
        self.assertEqual(r.status, health_pb2.HealthCheckResponse.SERVING)

    def test_same_step_autoreset_and_recovery(self):
        spec = self.create(COUNTDOWN, 2)
        self.assertIn("async", spec.host)
        endings = self.run_against_twins(spec, COUNTDOWN, [0, 1], 8, lambda t: (np.zeros(2, F32), [0, 0]))
        self.assertEqual(endings, [(3, [0]), (4, [1]), (6, [0]), (8, [1])])
        spec = self.create(RAISING, 2)
        self.reset(spec)
        self.assertStatus(grpc.StatusCode.INTERNAL, lambda: self.step(spec, [0.9, 0.0]), "boom", "must be reset")
        self.assertStatus(grpc.StatusCode.FAILED_PRECONDITION, lambda: self.step(spec, [0.0, 0.0]), "must be reset")
        self.reset(spec)  # new workers
        self.step(spec, [0.0, 0.0])


TOKEN = "t" * 8 + "0123456789abcdef0123456789abcdef"


class HostileClientTest(unittest.TestCase):
    """A host with a token, and clients that should not get what they ask for."""

    @classmethod
    def setUpClass(cls):
        cls.host = HostServer("127.0.0.1:0", token=TOKEN, max_sessions=3, session_idle_s=0.5).start()
        cls.channel = grpc.insecure_channel(cls.host.address)

    @classmethod
    def tearDownClass(cls):
        cls.channel.close()
        cls.host.stop(grace_s=0.5)

    def env(self, token=TOKEN):
        md = [("authorization", f"Bearer {token}")] if token is not None else []
        stub = env_pb2_grpc.EnvServiceStub(self.channel)
        return stub, md

    def refused(self, code, call, *needles):
        with self.assertRaises(grpc.RpcError) as cm:
            call()
        self.assertEqual(cm.exception.code(), code, cm.exception.details())
        for n in needles:
            self.assertIn(n, cm.exception.details())

    def test_no_token_or_a_wrong_one_is_refused_and_health_stays_open(self):
        stub, md = self.env()
        req = env_pb2.CreateSessionRequest(env_id="Pendulum-v1", num_envs=1)
        self.refused(grpc.StatusCode.UNAUTHENTICATED, lambda: stub.CreateSession(req, timeout=10), "missing bearer")
        self.refused(grpc.StatusCode.UNAUTHENTICATED,
                     lambda: stub.CreateSession(req, metadata=[("authorization", "Bearer " + "x" * 40)], timeout=10),
                     "bad bearer token")
        self.refused(grpc.StatusCode.UNAUTHENTICATED,
                     lambda: list(stub.StepStream(iter([env_pb2.EnvStepRequest(session_id="x")]), timeout=10)))
        r = health_pb2_grpc.HealthStub(self.channel).Check(health_pb2.HealthCheckRequest(service=""), timeout=10)
        self.assertEqual(r.status, health_pb2.HealthCheckResponse.SERVING)
        spec = stub.CreateSession(req, metadata=md, timeout=60)
        stub.CloseSession(env_pb2.CloseSessionRequest(session_id=spec.session_id), metadata=md, timeout=10)

    def test_a_refused_call_is_not_decoded(self):
        # Garbage bytes on CreateSession: with no token the answer is UNAUTHENTICATED, not the
        # INTERNAL of a message that failed to parse, so the body was never decoded.
        raw = self.channel.unary_unary("/maxent.v1.EnvService/CreateSession")
        self.refused(grpc.StatusCode.UNAUTHENTICATED, lambda: raw(b"\xff" * 1000, timeout=10))

    def test_session_flood_gets_resource_exhausted_and_idle_sessions_expire(self):
        stub, md = self.env()
        req = env_pb2.CreateSessionRequest(env_id="Pendulum-v1", num_envs=1)
        made = [stub.CreateSession(req, metadata=md, timeout=60) for _ in range(3)]
        self.refused(grpc.StatusCode.RESOURCE_EXHAUSTED, lambda: stub.CreateSession(req, metadata=md, timeout=60),
                     "--max-sessions 3")
        time.sleep(2.0)  # past the 0.5 s idle expiry and the reaper's next round
        self.refused(grpc.StatusCode.NOT_FOUND,
                     lambda: stub.Reset(env_pb2.EnvResetRequest(session_id=made[0].session_id), metadata=md, timeout=10))
        spec = stub.CreateSession(req, metadata=md, timeout=60)  # room again
        stub.CloseSession(env_pb2.CloseSessionRequest(session_id=spec.session_id), metadata=md, timeout=10)

    def test_a_huge_seed_list_is_refused_before_conversion(self):
        stub, md = self.env()
        spec = stub.CreateSession(env_pb2.CreateSessionRequest(env_id="Pendulum-v1", num_envs=1), metadata=md, timeout=60)
        self.addCleanup(stub.CloseSession, env_pb2.CloseSessionRequest(session_id=spec.session_id), metadata=md)
        t0 = time.monotonic()
        self.refused(grpc.StatusCode.INVALID_ARGUMENT,
                     lambda: stub.Reset(env_pb2.EnvResetRequest(session_id=spec.session_id, seeds=range(300_000)),
                                        metadata=md, timeout=30),
                     "300000 seeds for 1 copies")
        self.assertLess(time.monotonic() - t0, 10)

    def test_oversize_requests_are_refused(self):
        stub, md = self.env()
        big = env_pb2.EnvStepRequest(session_id="x", actions=bytes(5 << 20))
        self.refused(grpc.StatusCode.RESOURCE_EXHAUSTED, lambda: stub.Step(big, metadata=md, timeout=30))
        self.refused(grpc.StatusCode.RESOURCE_EXHAUSTED, lambda: stub.Step(big, timeout=30))


class ExposureTest(unittest.TestCase):
    def test_beyond_loopback_needs_a_token_or_insecure(self):
        with self.assertRaises(ValueError) as cm:
            HostServer("0.0.0.0:0")
        self.assertIn("--insecure", str(cm.exception))
        self.assertIn("maxent token new", str(cm.exception))
        HostServer("0.0.0.0:0", insecure=True).server.stop(None)
        HostServer("0.0.0.0:0", token=TOKEN).server.stop(None)

    def test_short_and_placeholder_tokens_are_refused(self):
        for bad in ("a", "x" * 31, "replace-me-with-a-random-token", "has a space" + "x" * 40):
            with self.assertRaises(ValueError, msg=bad):
                HostServer("127.0.0.1:0", token=bad)


class CommandLineTest(unittest.TestCase):
    """``python -m maxent_client.env_host`` as a real process."""

    def start(self, *args, env=None, cwd=None):
        e = dict(os.environ)
        e["PYTHONPATH"] = os.pathsep.join([ROOT, HERE] + ([e["PYTHONPATH"]] if e.get("PYTHONPATH") else []))
        e.update(env or {})
        return subprocess.Popen([sys.executable, "-m", "maxent_client.env_host", *args],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=e, cwd=cwd)

    def test_announces_serves_mujoco_and_stops_on_sigterm(self):
        with tempfile.TemporaryDirectory() as cwd:
            p = self.start("--listen", "127.0.0.1:0", cwd=cwd)
            try:
                line = p.stdout.readline()
                hello = json.loads(line)
                self.assertEqual(set(hello), {"listening", "pid"})
                self.assertEqual(hello["pid"], p.pid)
                self.assertTrue(hello["listening"].startswith("127.0.0.1:"))
                with grpc.insecure_channel(hello["listening"]) as ch:
                    r = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service=""), timeout=10)
                    self.assertEqual(r.status, health_pb2.HealthCheckResponse.SERVING)
                    env = env_pb2_grpc.EnvServiceStub(ch)
                    spec = env.CreateSession(env_pb2.CreateSessionRequest(env_id="HalfCheetah-v5", num_envs=2), timeout=60)
                    self.assertEqual((spec.max_episode_steps, len(spec.action_space.box.low)), (1000, 6))
                    env.Reset(env_pb2.EnvResetRequest(session_id=spec.session_id), timeout=60)
                    r = env.Step(env_pb2.EnvStepRequest(session_id=spec.session_id, actions=np.zeros(12, F32).tobytes()))
                    self.assertEqual(len(r.obs), 2 * 17 * 4)
                p.send_signal(signal.SIGTERM)
                self.assertEqual(p.wait(timeout=20), 0)
                self.assertEqual(p.stdout.read(), b"", "nothing but the one line on stdout")
                self.assertEqual(os.listdir(cwd), [], "the host leaves nothing (MUJOCO_LOG.TXT) in its cwd")
            finally:
                if p.poll() is None:
                    p.kill()
                    p.wait()
                p.stdout.close()
                p.stderr.close()

    def test_async_workers_route_mujoco_warnings_too(self):
        # The workers of `--vector async` run the module anew: they must install the MuJoCo
        # warning handler too, or MUJOCO_LOG.TXT lands in the cwd.
        with tempfile.TemporaryDirectory() as cwd:
            p = self.start("--listen", "127.0.0.1:0", "--vector", "async", cwd=cwd)
            try:
                addr = json.loads(p.stdout.readline())["listening"]
                with grpc.insecure_channel(addr) as ch:
                    env = env_pb2_grpc.EnvServiceStub(ch)
                    spec = env.CreateSession(env_pb2.CreateSessionRequest(env_id="HalfCheetah-v5", num_envs=2), timeout=60)
                    self.assertIn("async", spec.host)
                    env.Reset(env_pb2.EnvResetRequest(session_id=spec.session_id), timeout=60)
                    env.Step(env_pb2.EnvStepRequest(session_id=spec.session_id, actions=np.zeros(12, F32).tobytes()))
                p.send_signal(signal.SIGTERM)
                self.assertEqual(p.wait(timeout=30), 0)
                self.assertEqual(os.listdir(cwd), [])
            finally:
                if p.poll() is None:
                    p.kill()
                    p.wait()
                p.stdout.close()
                p.stderr.close()

    def test_says_what_to_install_without_gymnasium(self):
        with tempfile.TemporaryDirectory() as fake:
            os.makedirs(os.path.join(fake, "gymnasium"))
            with open(os.path.join(fake, "gymnasium", "__init__.py"), "w") as f:
                f.write("raise ImportError('No module named gymnasium', name='gymnasium')\n")
            p = self.start("--listen", "127.0.0.1:0", env={"PYTHONPATH": os.pathsep.join([fake, ROOT])})
            out, err = p.communicate(timeout=30)
            self.assertEqual(p.returncode, 2)
            self.assertEqual(out, b"")
            self.assertIn(b"pip install 'maxent-client[gymnasium]'", err)

    def test_bad_listen_address(self):
        p = self.start("--listen", "nonsense")
        out, err = p.communicate(timeout=30)
        self.assertEqual(p.returncode, 1)
        self.assertIn(b"HOST:PORT", err)


if __name__ == "__main__":
    unittest.main()
