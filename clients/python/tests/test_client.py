"""Unit tests of the Python client against in-process fake services (no maxent binary needed).

    cd clients/python && .venv/bin/python -m unittest discover -s tests -v
"""

import json
import math
import os
import struct
import subprocess
import sys
import queue
import threading
import time
import unittest
from concurrent import futures

import grpc
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from maxent_client import PolicyClient, ReplayWriter, Xoshiro256pp, maxent_eval_starts, target_of  # noqa: E402
from maxent_client._proto.maxent.v1 import (  # noqa: E402
    common_pb2,
    policy_pb2,
    policy_pb2_grpc,
    replay_pb2,
    replay_pb2_grpc,
)


class FakePolicy(policy_pb2_grpc.PolicyServiceServicer):
    """Pendulum-v1's spaces; acts with a = clip(-0.5·θ̇, ±2) (deterministic) and counts calls."""

    def __init__(self):
        self.calls = 0
        self.rows = 0
        self.auth = []

    def GetSpec(self, request, context):
        self.auth.append(dict(context.invocation_metadata()).get("authorization"))
        return policy_pb2.PolicySpec(
            env_id="Pendulum-v1",
            observation_space=common_pb2.Space(box=common_pb2.BoxSpace(low=[-1, -1, -8], high=[1, 1, 8])),
            action_space=common_pb2.Space(box=common_pb2.BoxSpace(low=[-2], high=[2])),
            policy_version=7,
        )

    def Act(self, request, context):
        obs = np.asarray(request.observations, dtype=np.float32)
        if request.batch_size == 0 or obs.size != 3 * request.batch_size:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, f"{obs.size} floats for {request.batch_size} rows of 3")
        self.calls += 1
        self.rows += request.batch_size
        obs = obs.reshape(-1, 3)
        a = np.clip(-0.5 * obs[:, 2], -2, 2)
        return policy_pb2.ActResponse(
            actions=a.tolist(), log_probs=[0.0] * len(a), policy_version=7, action_dim=1
        )


class FakeReplay(replay_pb2_grpc.ReplayServiceServicer):
    """One table 'replay' (3, 1); keeps every inserted batch and acks in order."""

    def __init__(self):
        self.batches = []
        self.requests = []
        self.stored = set()
        self.lose_acks = 0

    def Info(self, request, context):
        return replay_pb2.InfoResponse(
            tables=[replay_pb2.TableInfo(name="replay", obs_dim=3, act_dim=1, capacity=100,
                                         size=sum(b.n for b in self.batches),
                                         inserted=sum(b.n for b in self.batches))]
        )

    def InsertBatch(self, r, context):
        self.requests.append(r)
        key = (r.producer, r.epoch, r.producer_seq)
        if r.producer and key in self.stored:
            return replay_pb2.InsertResponse(request_id=r.request_id, duplicate=True)
        self.batches.append(r.batch)
        self.stored.add(key)
        if self.lose_acks > 0:
            # Stored, but the ack never arrives: the crash that duplicates at-least-once data.
            self.lose_acks -= 1
            context.abort(grpc.StatusCode.UNAVAILABLE, "replay went away")
        return replay_pb2.InsertResponse(request_id=r.request_id, seq=len(self.batches), inserted=r.batch.n)


def serve(servicer, add, uds=None):
    """Serves on a free loopback port, or on the Unix socket ``uds``; the URL to give clients."""
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    add(servicer, server)
    if uds is not None:
        server.add_insecure_port(f"unix:{uds}")
        server.start()
        return server, f"unix:{uds}"
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    return server, f"http://127.0.0.1:{port}"


class RngTest(unittest.TestCase):
    def test_matches_maxent_env_step_resets(self):
        # `maxent env step --env Pendulum-v1 --seed S` prints its reset observation first.
        want = {
            0: [0.574734628200531, -0.8183398842811584, -0.25309401750564575],
            1000003: [-0.6156110167503357, 0.7880501747131348, -0.7654232978820801],
            42: [-0.9225246906280518, 0.38593801856040955, -0.09251812100410461],
        }
        for seed, obs in want.items():
            r = Xoshiro256pp(seed)
            th, thd = r.uniform_in(-math.pi, math.pi), r.uniform_in(-1, 1)
            got = [math.cos(th), math.sin(th), thd]
            for g, w in zip(got, obs):
                self.assertAlmostEqual(g, w, delta=1e-6, msg=f"seed {seed}")

    def test_eval_starts_use_the_train_seed_offset(self):
        (th, thd), = maxent_eval_starts("Pendulum-v1", 0, 1)
        self.assertAlmostEqual(math.cos(th), -0.6156110167503357, delta=1e-6)
        self.assertAlmostEqual(thd, -0.7654232978820801, delta=1e-6)
        with self.assertRaises(ValueError):
            maxent_eval_starts("CartPole-v1", 0, 1)


class ChannelTest(unittest.TestCase):
    def test_targets(self):
        self.assertEqual(target_of("http://127.0.0.1:5/"), "127.0.0.1:5")
        self.assertEqual(target_of("localhost:5"), "localhost:5")
        self.assertEqual(target_of("https://h:7/"), "h:7")
        self.assertEqual(target_of("unix:/tmp/p.sock"), "unix:/tmp/p.sock")
        self.assertEqual(target_of(" unix:///tmp/p.sock"), "unix:///tmp/p.sock")
        self.assertEqual(target_of("unix:run/p.sock"), "unix:run/p.sock")
        with self.assertRaises(ValueError):
            target_of("unix:")
        with self.assertRaises(ValueError):
            target_of("shm://replay")


class StreamingFakePolicy(FakePolicy):
    """FakePolicy with ActStream: each request answered in-band (errors too), out of order."""

    def __init__(self):
        super().__init__()
        self.lock = threading.Lock()
        self.streams = 0
        self.stream_auth = []

    def ActStream(self, request_iterator, context):
        self.streams += 1
        self.stream_auth.append(dict(context.invocation_metadata()).get("authorization"))
        answers = queue.Queue()
        rng = np.random.default_rng(self.streams)

        def answer(m, delay):
            time.sleep(delay)  # a random delay per request: answers come back out of order
            r = m.request
            obs = np.asarray(r.observations, dtype=np.float32)
            if r.batch_size == 0 or obs.size != 3 * r.batch_size:
                answers.put(policy_pb2.ActStreamResponse(
                    id=m.id, code=grpc.StatusCode.INVALID_ARGUMENT.value[0],
                    message=f"{obs.size} floats for {r.batch_size} rows of 3"))
                return
            with self.lock:
                self.rows += r.batch_size
            a = np.clip(-0.5 * obs.reshape(-1, 3)[:, 2], -2, 2)
            answers.put(policy_pb2.ActStreamResponse(id=m.id, response=policy_pb2.ActResponse(
                actions=a.tolist(), log_probs=[0.0] * len(a), policy_version=7, action_dim=1)))

        def read():
            n = 0
            try:
                for m in request_iterator:
                    n += 1
                    threading.Thread(target=answer, args=(m, float(rng.uniform(0, 0.003)))).start()
            except grpc.RpcError:
                pass  # the client cancelled the stream
            finally:
                answers.put(("end", n))

        threading.Thread(target=read, daemon=True).start()
        sent, total = 0, None
        while total is None or sent < total:
            a = answers.get()
            if isinstance(a, tuple):
                total = a[1]
                continue
            sent += 1
            yield a


class PolicyClientTest(unittest.TestCase):
    fake_class = FakePolicy

    def setUp(self):
        self.fake = self.fake_class()
        self.server, self.url = serve(self.fake, policy_pb2_grpc.add_PolicyServiceServicer_to_server)

    def tearDown(self):
        self.server.stop(None)

    def test_token_goes_on_every_call(self):
        old = os.environ.pop("MAXENT_AUTH_TOKEN", None)
        try:
            with PolicyClient(self.url) as pi:
                pi.spec()
            with PolicyClient(self.url, token="s3cret") as pi:
                pi.spec()
            os.environ["MAXENT_AUTH_TOKEN"] = "from-env"
            with PolicyClient(self.url) as pi:
                pi.spec()
            with self.assertRaises(ValueError):
                PolicyClient(self.url, token="has space")
        finally:
            os.environ.pop("MAXENT_AUTH_TOKEN", None)
            if old is not None:
                os.environ["MAXENT_AUTH_TOKEN"] = old
        self.assertEqual(self.fake.auth, [None, "Bearer s3cret", "Bearer from-env"])

    def test_spec_and_act(self):
        with PolicyClient(self.url) as pi:
            s = pi.spec()
            self.assertEqual(s.env_id, "Pendulum-v1")
            self.assertEqual(s.observation_space.flat_dim, 3)
            self.assertEqual(s.action_space.flat_dim, 1)
            np.testing.assert_array_equal(s.action_space.high, [2.0])
            r = pi.act(np.array([[1, 0, 2], [0, 1, -8]], np.float32))
            self.assertEqual(r.actions.shape, (2, 1))
            np.testing.assert_allclose(r.actions[:, 0], [-1.0, 2.0])
            self.assertEqual(r.policy_version, 7)
            self.assertEqual(pi.act([1, 0, 2]).actions.shape, (1, 1))
            with self.assertRaises(grpc.RpcError) as e:
                pi.act(np.zeros((2, 2), np.float32))
            self.assertEqual(e.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
            self.assertIn("4 floats for 2 rows of 3", e.exception.details())
            np.testing.assert_allclose(pi.act([0, 1, -2]).actions[:, 0], [1.0])  # and acts on
        self.assertEqual(self.fake.calls, 3, "no ActStream on this server: unary Act calls")

    def test_rollout_example_drives_gymnasium(self):
        out = subprocess.run(
            [sys.executable, os.path.join(ROOT, "examples", "pendulum_rollout.py"),
             "--addr", self.url, "--episodes", "3", "--seed", "0"],
            capture_output=True, text=True, check=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        self.assertEqual(r["episodes"], 3)
        self.assertEqual(r["steps"], 600)
        self.assertEqual(self.fake.rows, 600)
        # The same episodes computed here, with the same start states and controller.
        import gymnasium as gym
        env = gym.make("Pendulum-v1")
        want = []
        for i, st in enumerate(maxent_eval_starts("Pendulum-v1", 0, 3)):
            env.reset(seed=i)
            env.unwrapped.state = np.array(st)
            obs, ret, done = env.unwrapped._get_obs(), 0.0, False
            while not done:
                a = np.clip(-0.5 * np.float32(obs[2]), -2, 2).astype(np.float32)
                obs, rew, term, trunc, _ = env.step(np.array([a], np.float32))
                ret += float(rew)
                done = term or trunc
            want.append(ret)
        np.testing.assert_allclose(r["returns"], want, rtol=1e-9)
        self.assertAlmostEqual(r["mean_return"], sum(want) / 3, places=6)


# A client program that acts and exits without closing anything (or after closing it all): it
# must exit at once, and no thread but the main one may exist once it has connected and acted.
LEFT_OPEN = r"""
import sys, threading
sys.path.insert(0, sys.argv[1])
from maxent_client import PolicyClient
pi = PolicyClient(sys.argv[2])
pi.spec()
for _ in range(50):
    pi.act([0.0, 1.0, 0.5])
print(threading.active_count(), [t.name for t in threading.enumerate()], flush=True)
if sys.argv[3] == "close":
    pi.close()
"""


class StreamingPolicyClientTest(PolicyClientTest):
    """The same client against a server with ActStream: it still acts with unary calls only."""

    fake_class = StreamingFakePolicy

    def test_spec_and_act(self):
        with PolicyClient(self.url, token="tok") as pi:
            pi.spec()
            r = pi.act(np.array([[1, 0, 2], [0, 1, -8]], np.float32))
            np.testing.assert_allclose(r.actions[:, 0], [-1.0, 2.0])
            self.assertEqual(r.policy_version, 7)
            with self.assertRaises(grpc.RpcError) as e:
                pi.act(np.zeros((2, 2), np.float32))
            self.assertEqual(e.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
            self.assertIn("4 floats for 2 rows of 3", e.exception.details())
            np.testing.assert_allclose(pi.act([0, 1, -2]).actions[:, 0], [1.0])  # and acts on
        self.assertEqual((self.fake.calls, self.fake.streams), (2, 0))
        self.assertEqual(self.fake.auth, ["Bearer tok"])

    def test_threads_share_one_client_and_get_their_own_answers(self):
        errors = []
        with PolicyClient(self.url) as pi:
            def worker(w):
                for j in range(40):
                    v = float((w * 40 + j) % 7 - 3)
                    got = float(pi.act(np.array([[0, 0, v]], np.float32)).actions[0, 0])
                    if got != float(np.clip(-0.5 * v, -2, 2)):
                        errors.append((w, j, v, got))
            threads = [threading.Thread(target=worker, args=(w,)) for w in range(6)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        self.assertEqual(errors, [])
        self.assertEqual((self.fake.calls, self.fake.streams, self.fake.rows), (240, 0, 240))

    def test_a_program_exits_at_once_with_no_client_thread_left(self):
        # grpcio runs streams and channel_ready_future on daemon threads; one frozen at exit
        # holding a call's lock hung programs in that call's finalizer. The client starts none.
        for how in ("close", "left-open"):
            t0 = time.monotonic()
            out = subprocess.run([sys.executable, "-X", "faulthandler", "-c", LEFT_OPEN, ROOT, self.url, how],
                                 capture_output=True, text=True, timeout=60)
            self.assertEqual(out.returncode, 0, out.stderr)
            self.assertEqual(out.stdout.split()[0], "1", f"{how}: threads besides the main one: {out.stdout}")
            self.assertLess(time.monotonic() - t0, 30, how)


class UnixSocketPolicyClientTest(StreamingPolicyClientTest):
    """The same tests with the server on a Unix socket and the client given unix:PATH."""

    def setUp(self):
        import tempfile
        self.fake = self.fake_class()
        self.dir = tempfile.TemporaryDirectory(prefix="maxent-uds-")
        path = os.path.join(self.dir.name, "policy.sock")
        self.server, self.url = serve(self.fake, policy_pb2_grpc.add_PolicyServiceServicer_to_server, uds=path)
        self.assertTrue(self.url.startswith("unix:/"), self.url)

    def tearDown(self):
        super().tearDown()
        self.dir.cleanup()


class ReplayWriterTest(unittest.TestCase):
    def setUp(self):
        self.fake = FakeReplay()
        self.server, self.url = serve(self.fake, replay_pb2_grpc.add_ReplayServiceServicer_to_server)

    def tearDown(self):
        self.server.stop(None)

    def test_batches_on_the_wire(self):
        with ReplayWriter(self.url, actor_id=9, batch_size=4) as w:
            self.assertEqual((w.obs_dim, w.act_dim), (3, 1))
            for i in range(10):
                w.add([i, 0.5, -1], [0.25 * i], -float(i), [i + 1, 2, 3],
                      terminated=(i == 3), truncated=(i == 9), episode_id=100 + (i > 3), policy_version=i)
        self.assertEqual(w.inserted, 10)
        self.assertEqual([b.n for b in self.fake.batches], [4, 4, 2])
        b = self.fake.batches[0]
        self.assertEqual((b.obs_dim, b.act_dim), (3, 1))
        self.assertEqual(struct.unpack("<12f", b.obs), (0, .5, -1, 1, .5, -1, 2, .5, -1, 3, .5, -1))
        self.assertEqual(struct.unpack("<4f", b.action), (0, .25, .5, .75))
        self.assertEqual(struct.unpack("<4f", b.reward), (0, -1, -2, -3))
        self.assertEqual(struct.unpack("<3f", b.next_obs[:12]), (1, 2, 3))
        self.assertEqual(b.terminated, bytes([0, 0, 0, 1]))
        self.assertEqual(b.truncated, bytes([0, 0, 0, 0]))
        self.assertEqual(list(b.actor_id), [9] * 4)
        self.assertEqual(list(b.episode_id), [100] * 4)
        self.assertEqual(list(b.policy_version), [0, 1, 2, 3])
        last = self.fake.batches[2]
        self.assertEqual(last.truncated, bytes([0, 1]))
        self.assertEqual(list(last.episode_id), [101, 101])

    def test_a_lost_ack_is_resent_with_the_same_tag_and_stored_once(self):
        self.fake.lose_acks = 1
        w = ReplayWriter(self.url, batch_size=100)
        for i in range(3):
            w.add([i, 0, 0], [0], 0, [i, 0, 0], False, False, 0)
        with self.assertRaises(grpc.RpcError):
            w.flush()
        # More transitions while the first batch is unacknowledged: they go in a batch of their own.
        w.add([7, 0, 0], [0], 0, [7, 0, 0], False, False, 0)
        self.assertEqual(w.flush(), 1)
        w.close()
        tags = [(r.producer, r.epoch, r.producer_seq) for r in self.fake.requests]
        self.assertEqual(len(tags), 3)
        self.assertEqual(tags[0], tags[1], "the resend must carry the first copy's tag")
        self.assertEqual(tags[2][2], tags[0][2] + 1)
        self.assertTrue(tags[0][0] and tags[0][1] > 0)
        self.assertEqual(self.fake.requests[1].batch, self.fake.requests[0].batch)
        self.assertEqual([b.n for b in self.fake.batches], [3, 1])
        self.assertEqual((w.inserted, w.duplicates), (1, 1))

    def test_untagged_writer_sends_no_tag(self):
        with ReplayWriter(self.url, producer="") as w:
            w.add([1, 2, 3], [0], 0, [1, 2, 3], False, False, 0)
        r = self.fake.requests[0]
        self.assertEqual((r.producer, r.epoch, r.producer_seq), ("", 0, 0))

    def test_wrong_sizes_are_refused(self):
        with ReplayWriter(self.url) as w:
            with self.assertRaises(ValueError):
                w.add([1, 2], [0], 0, [1, 2, 3], False, False, 0)
            with self.assertRaises(ValueError):
                w.add([1, 2, 3], [0, 1], 0, [1, 2, 3], False, False, 0)
        with self.assertRaises(ValueError):
            ReplayWriter(self.url, table="nope")


if __name__ == "__main__":
    unittest.main()
