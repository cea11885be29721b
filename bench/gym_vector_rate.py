"""Env steps/s of a Gymnasium env: raw ``gymnasium.vector`` against the same through the env host.

    clients/python/.venv/bin/python bench/gym_vector_rate.py --env HalfCheetah-v5 [--ks 1,8,32]
        [--seconds 3] [--rounds 3] [--no-host] [--addr HOST:PORT]

For each K it times, in interleaved windows (the machine is shared and noisy):

- ``raw``: a ``SyncVectorEnv`` of K ``gymnasium.make`` copies (same-step autoreset, the
  default ``copy=True``) stepped in a loop;
- ``host``: the same env through ``python -m maxent_client.env_host`` (started here on
  127.0.0.1:0 unless ``--addr`` names a running one) with a minimal blocking Python gRPC client:
  one ``Step`` per vector step, actions as f32 bytes.

Both use the same pre-drawn uniform random actions (so drawing them is not timed). env steps/s
counts K env steps per vector step. Each window also reports the CPU time per vector step
(``cpu_us``: this process for raw; client plus host process for host, the host's read from
/proc when this script started it), which a loaded machine distorts less than wall time.
stdout: one JSON line per window, then one summary line per K with the medians and
``host_over_raw``; progress on stderr.
"""

import argparse
import json
import os
import platform
import queue
import statistics
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "clients", "python"))

import grpc  # noqa: E402
import gymnasium  # noqa: E402
from gymnasium.vector import AutoresetMode, SyncVectorEnv  # noqa: E402

from maxent_client._proto.maxent.v1 import env_pb2, env_pb2_grpc  # noqa: E402
from maxent_client.env_host import route_mujoco_log  # noqa: E402

ACTION_POOL = 64


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def action_pool(space, k: int, seed: int) -> np.ndarray:
    """``ACTION_POOL`` batches of K uniform actions (float32; a discrete action as its index)."""
    rng = np.random.default_rng(seed)
    if isinstance(space, gymnasium.spaces.Discrete):
        return rng.integers(0, space.n, size=(ACTION_POOL, k, 1)).astype(np.float32)
    low = np.nan_to_num(space.low.reshape(-1), neginf=-1.0).astype(np.float32)
    high = np.nan_to_num(space.high.reshape(-1), posinf=1.0).astype(np.float32)
    return rng.uniform(low, high, size=(ACTION_POOL, k, low.size)).astype(np.float32)


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def time_raw(env_id: str, k: int, seconds: float, seed: int) -> dict:
    vec = SyncVectorEnv([lambda: gymnasium.make(env_id)] * k, autoreset_mode=AutoresetMode.SAME_STEP)
    single = vec.single_action_space
    pool = action_pool(single, k, seed)
    if isinstance(single, gymnasium.spaces.Discrete):
        batches = [a.reshape(k).astype(np.int64) for a in pool]
    else:
        batches = [a.reshape((k,) + single.shape) for a in pool]
    vec.reset(seed=seed)
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while True:
        for a in batches:
            vec.step(a)
        n += len(batches)
        dt = time.perf_counter() - t0
        if dt >= seconds:
            break
    cpu = time.process_time() - c0
    vec.close()
    return {"vector_steps": n, "seconds": dt, "cpu_s": cpu}


def lockstep(stream_method):
    """A Step function over one StepStream: each call sends a request and waits for its answer,
    as an actor must (its next action needs this observation)."""
    q: "queue.Queue" = queue.Queue()
    responses = stream_method(iter(q.get, None))

    def step(req):
        q.put(req)
        return next(responses)

    def close():
        q.put(None)
        for _ in responses:
            pass

    return step, close


def time_host(stub, env_id: str, k: int, seconds: float, seed: int, host_pid=None, stream=False) -> dict:
    spec = stub.CreateSession(env_pb2.CreateSessionRequest(env_id=env_id, num_envs=k, seed=seed))
    sid = spec.session_id
    try:
        space = gymnasium.make(env_id).action_space
        pool = [a.tobytes() for a in action_pool(space, k, seed)]
        requests = [env_pb2.EnvStepRequest(session_id=sid, actions=a) for a in pool]
        stub.Reset(env_pb2.EnvResetRequest(session_id=sid))
        step, close = (lockstep(stub.StepStream) if stream else (stub.Step, lambda: None))
        h0 = process_cpu_s(host_pid) if host_pid else 0.0
        n, t0, c0 = 0, time.perf_counter(), time.process_time()
        while True:
            for req in requests:
                step(req)
            n += len(requests)
            dt = time.perf_counter() - t0
            if dt >= seconds:
                break
        client_cpu = time.process_time() - c0
        host_cpu = process_cpu_s(host_pid) - h0 if host_pid else None
        close()
    finally:
        stub.CloseSession(env_pb2.CloseSessionRequest(session_id=sid))
    out = {"vector_steps": n, "seconds": dt, "client_cpu_s": client_cpu}
    if host_cpu is not None:
        out["host_cpu_s"] = host_cpu
        out["cpu_s"] = client_cpu + host_cpu
    return out


def start_host() -> tuple:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.path.join(ROOT, "clients", "python"), env.get("PYTHONPATH", "")])
    proc = subprocess.Popen(
        [sys.executable, "-m", "maxent_client.env_host", "--listen", "127.0.0.1:0", "--log-level", "WARNING"],
        stdout=subprocess.PIPE, env=env,
    )
    line = proc.stdout.readline()
    if not line:
        proc.wait()
        raise SystemExit(f"the env host exited ({proc.returncode}) before announcing its port")
    return proc, json.loads(line)["listening"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--ks", default="1,8,32", help="copies per vector env, comma-separated")
    p.add_argument("--seconds", type=float, default=3.0, help="length of one timing window")
    p.add_argument("--rounds", type=int, default=3, help="interleaved raw/host windows per K")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-host", action="store_true", help="time only the raw vector env")
    p.add_argument("--addr", help="a running env host (default: start one here)")
    args = p.parse_args()
    ks = [int(x) for x in args.ks.split(",")]
    cpu = cpu_model()
    route_mujoco_log()  # MuJoCo's warnings to stderr, not ./MUJOCO_LOG.TXT

    proc, stub = None, None
    if not args.no_host:
        addr = args.addr
        if addr is None:
            proc, addr = start_host()
        channel = grpc.insecure_channel(addr)
        grpc.channel_ready_future(channel).result(timeout=30)
        stub = env_pb2_grpc.EnvServiceStub(channel)
    try:
        for k in ks:
            rates = {"raw": [], "host": [], "stream": []}
            cpus = {"raw": {}, "host": {}, "stream": {}}
            for r in range(args.rounds):
                modes = ["raw"] if args.no_host else (["raw", "host", "stream"] if r % 2 == 0 else ["stream", "host", "raw"])
                for mode in modes:
                    if mode == "raw":
                        m = time_raw(args.env, k, args.seconds, args.seed + r)
                    else:
                        m = time_host(stub, args.env, k, args.seconds, args.seed + r, proc.pid if proc else None,
                                      stream=mode == "stream")
                    rate = k * m["vector_steps"] / m["seconds"]
                    rates[mode].append(rate)
                    line = {"env": args.env, "k": k, "mode": mode, "round": r,
                            "vector_steps": m["vector_steps"], "seconds": round(m["seconds"], 3),
                            "env_steps_per_s": round(rate, 1)}
                    for key in ("cpu_s", "client_cpu_s", "host_cpu_s"):
                        if key in m:
                            line[key.replace("_s", "_us")] = round(m[key] / m["vector_steps"] * 1e6, 1)
                            cpus[mode].setdefault(key, []).append(m[key] / m["vector_steps"] * 1e6)
                    print(json.dumps(line), flush=True)
                    print(f"[bench] {args.env} K={k} {mode} round {r}: {rate:.0f} env steps/s", file=sys.stderr)
            summary = {"env": args.env, "k": k, "summary": True, "cpu": cpu,
                       "raw_env_steps_per_s": round(statistics.median(rates["raw"]), 1)}
            summary["raw_cpu_us_per_vector_step"] = round(statistics.median(cpus["raw"]["cpu_s"]), 1)
            for mode in ("host", "stream"):
                if not rates[mode]:
                    continue
                summary[f"{mode}_env_steps_per_s"] = round(statistics.median(rates[mode]), 1)
                summary[f"{mode}_over_raw"] = round(summary[f"{mode}_env_steps_per_s"] / summary["raw_env_steps_per_s"], 3)
                for key in ("cpu_s", "client_cpu_s", "host_cpu_s"):
                    if key in cpus[mode]:
                        summary[f"{mode}_" + key.replace("_s", "_us_per_vector_step")] = round(statistics.median(cpus[mode][key]), 1)
                if "cpu_s" in cpus[mode]:
                    # The rate if CPU were the only limit: raw CPU per step over host CPU per step.
                    summary[f"cpu_bound_{mode}_over_raw"] = round(summary["raw_cpu_us_per_vector_step"] / summary[f"{mode}_cpu_us_per_vector_step"], 3)
            print(json.dumps(summary), flush=True)
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=30)


if __name__ == "__main__":
    main()
