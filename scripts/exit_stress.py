#!/usr/bin/env python3
"""Runs the Python example clients many times, in parallel and under CPU load, and counts how
each run ended: a clean exit, a failure, or a hang (no exit within --hang-s of starting).

    python3 scripts/exit_stress.py --bin target/release/maxent --runs 500 --parallel 6 --load 2

It trains a tiny Pendulum-v1 checkpoint, serves it (`maxent serve`, TCP and a Unix socket),
starts `maxent replay` (TCP and a Unix socket), then cycles through these clients:

  rollout-tcp     examples/pendulum_rollout.py --addr http://...      (PolicyClient over TCP)
  rollout-uds     examples/pendulum_rollout.py --addr unix:...        (over the Unix socket)
  actor-tcp       examples/gym_actor.py, policy and replay over TCP   (PolicyClient + ReplayWriter)
  actor-uds       examples/gym_actor.py, both over Unix sockets
  env-host        python -m maxent_client.env_host, a session stepped over gRPC, then SIGTERM

For each run it records the exit status, the wall time, and the lag from the run's last output
(for env-host: from its SIGTERM) to its exit. A run still alive at --hang-s is a hang: its
threads are dumped (py-spy when it is installed, then SIGABRT, which Python's faulthandler
answers with every thread's traceback, since each run has PYTHONFAULTHANDLER=1), and the dump is
kept in the report. --load N runs N busy-looping processes beside the clients for the whole run
(they stop with it).

Prints a JSON line per run and a summary line; writes OUT/report.json and OUT/hangs/*.txt.
Exits 1 if any run hung, failed, or took longer than --max-exit-lag-s from its last output to
its exit.
"""

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLIENT = os.path.join(ROOT, "clients", "python")
EXAMPLES = os.path.join(CLIENT, "examples")
KINDS = ("rollout-tcp", "rollout-uds", "actor-tcp", "actor-uds", "env-host")

# The env-host run: a session, steps over unary Step, then the parent SIGTERMs the host. The
# client side of this is the script itself (stdin), so the host is what is measured.
ENV_HOST_CLIENT = r"""
import json, sys
sys.path.insert(0, %(client)r)
import grpc
from maxent_client._proto.maxent.v1 import env_pb2, env_pb2_grpc
addr = sys.argv[1]
with grpc.insecure_channel(addr) as ch:
    stub = env_pb2_grpc.EnvServiceStub(ch)
    spec = stub.CreateSession(env_pb2.CreateSessionRequest(env_id="Pendulum-v1", num_envs=2), timeout=30, wait_for_ready=True)
    stub.Reset(env_pb2.EnvResetRequest(session_id=spec.session_id), timeout=30)
    for _ in range(20):
        stub.Step(env_pb2.EnvStepRequest(session_id=spec.session_id, actions=bytes(8)), timeout=30)
print(json.dumps({"ok": True}))
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, proc: subprocess.Popen, what: str, within_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < within_s:
        if proc.poll() is not None:
            raise SystemExit(f"{what} exited with {proc.returncode} before listening")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.05)
    raise SystemExit(f"{what} did not listen on {port} within {within_s} s")


def dump_threads(pid: int) -> str:
    """py-spy's view of a hung process (Python and native frames), when py-spy is here."""
    spy = shutil.which("py-spy") or os.path.join(os.path.dirname(sys.executable), "py-spy")
    if not os.path.exists(spy):
        return "(no py-spy: see the faulthandler dump in stderr)\n"
    try:
        o = subprocess.run([spy, "dump", "--native", "--pid", str(pid)], capture_output=True, text=True, timeout=30)
        return o.stdout + o.stderr
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"(py-spy failed: {e})\n"


class Reader(threading.Thread):
    """Drains one pipe, remembering when the last byte arrived."""

    def __init__(self, pipe):
        super().__init__(daemon=True)
        self.pipe, self.chunks, self.last = pipe, [], None
        self.start()

    def run(self):
        for chunk in iter(lambda: self.pipe.read1(65536), b""):
            self.chunks.append(chunk)
            self.last = time.monotonic()

    def text(self) -> str:
        return b"".join(self.chunks).decode(errors="replace")


def run_one(i: int, kind: str, cfg: dict, a) -> dict:
    py = a.python
    env = dict(os.environ, PYTHONFAULTHANDLER="1", PYTHONUNBUFFERED="1")
    env.pop("MAXENT_AUTH_TOKEN", None)
    term_at = None
    if kind.startswith("rollout"):
        addr = cfg["policy_tcp"] if kind.endswith("tcp") else cfg["policy_uds"]
        cmd = [py, os.path.join(EXAMPLES, "pendulum_rollout.py"), "--addr", addr, "--episodes", "1",
               "--seed", str(i), "--starts", "gymnasium" if i % 2 else "maxent"]
    elif kind.startswith("actor"):
        tcp = kind.endswith("tcp")
        cmd = [py, os.path.join(EXAMPLES, "gym_actor.py"),
               "--replay", cfg["replay_tcp"] if tcp else cfg["replay_uds"],
               "--policy", cfg["policy_tcp"] if tcp else cfg["policy_uds"],
               "--steps", "300", "--batch-size", "128", "--actor-id", str(1000 + i)]
    else:
        cmd = [py, "-m", "maxent_client.env_host", "--listen", "127.0.0.1:0", "--log-level", "WARNING"]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, cwd=CLIENT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    out, err = Reader(p.stdout), Reader(p.stderr)
    note = ""
    if kind == "env-host":
        # The ready line names the address; drive a session, then stop the host as a supervisor would.
        deadline = t0 + a.hang_s
        while not out.chunks and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.01)
        try:
            addr = json.loads(out.text().splitlines()[0])["listening"]
            c = subprocess.run([py, "-c", ENV_HOST_CLIENT % {"client": CLIENT}, addr], capture_output=True,
                               text=True, timeout=a.hang_s, env=env)
            if c.returncode != 0:
                note = f"session client failed: {c.stderr[-800:]}"
        except (IndexError, KeyError, ValueError, subprocess.TimeoutExpired) as e:
            note = f"no session: {e!r}"
        term_at = time.monotonic()
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    hung = False
    try:
        p.wait(timeout=max(0.1, t0 + a.hang_s - time.monotonic()))
    except subprocess.TimeoutExpired:
        hung = True
        spy = dump_threads(p.pid)
        p.send_signal(signal.SIGABRT)  # faulthandler prints every thread's traceback
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    end = time.monotonic()
    out.join(5)
    err.join(5)
    last = term_at if kind == "env-host" else max([t for t in (out.last, err.last) if t is not None], default=t0)
    r = {
        "run": i, "kind": kind, "rc": p.returncode, "hung": hung, "wall_s": round(end - t0, 3),
        "exit_lag_s": None if hung else round(end - last, 3),
    }
    r["failed"] = (not hung) and (p.returncode != 0 or bool(note))
    if hung or r["failed"]:
        os.makedirs(os.path.join(a.out, "hangs" if hung else "failures"), exist_ok=True)
        path = os.path.join(a.out, "hangs" if hung else "failures", f"{i:05d}-{kind}.txt")
        with open(path, "w") as f:
            f.write(f"$ {' '.join(cmd)}\nrc {p.returncode}, wall {end - t0:.1f} s {note}\n")
            if hung:
                f.write(f"\n--- py-spy dump (before SIGABRT) ---\n{spy}")
            f.write(f"\n--- stdout ---\n{out.text()[-4000:]}\n--- stderr ---\n{err.text()[-12000:]}\n")
        r["report"] = path
    return r


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "maxent"), help="the maxent binary")
    p.add_argument("--python", default=os.path.join(CLIENT, ".venv", "bin", "python"),
                   help="the Python with the client's requirements (default: clients/python/.venv)")
    p.add_argument("--runs", type=int, default=500, help="client runs in all, cycling through the kinds")
    p.add_argument("--parallel", type=int, default=6, help="client runs at once")
    p.add_argument("--load", type=int, default=2, help="busy-looping processes beside them")
    p.add_argument("--kinds", default=",".join(KINDS), help=f"comma-separated subset of {','.join(KINDS)}")
    p.add_argument("--hang-s", type=float, default=60.0, help="a run alive this long after its start is a hang")
    p.add_argument("--max-exit-lag-s", type=float, default=1.0,
                   help="longest allowed time from a run's last output (env-host: its SIGTERM) to its exit")
    p.add_argument("--out", default=None, help="report directory (default: a temp dir)")
    a = p.parse_args()
    kinds = [k for k in a.kinds.split(",") if k]
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        p.error(f"unknown kinds {bad}; choose from {KINDS}")
    if not os.path.exists(a.bin):
        p.error(f"no maxent binary at {a.bin} (cargo build --release -p maxent-cli)")
    if not os.path.exists(a.python):
        p.error(f"no Python at {a.python} (bash clients/python/setup-venv.sh)")
    a.out = a.out or tempfile.mkdtemp(prefix="exit-stress-")
    os.makedirs(a.out, exist_ok=True)
    work = tempfile.mkdtemp(prefix="exit-stress-work-")
    procs = []
    try:
        run = os.path.join(work, "run")
        subprocess.run([a.bin, "train", "--env", "Pendulum-v1", "--steps", "600", "--seed", "0", "--out", run],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        pp, rp = free_port(), free_port()
        psock, rsock = os.path.join(work, "policy.sock"), os.path.join(work, "replay.sock")
        log = open(os.path.join(a.out, "servers.log"), "w")
        serve = subprocess.Popen([a.bin, "serve", "--checkpoint", run, "--listen", f"127.0.0.1:{pp}", "--uds", psock],
                                 stdout=log, stderr=log)
        procs.append(serve)
        replay = subprocess.Popen([a.bin, "replay", "--listen", f"127.0.0.1:{rp}", "--uds", rsock, "--env",
                                   "Pendulum-v1", "--data-dir", os.path.join(work, "replay")], stdout=log, stderr=log)
        procs.append(replay)
        wait_port(pp, serve, "maxent serve")
        wait_port(rp, replay, "maxent replay")
        cfg = {"policy_tcp": f"http://127.0.0.1:{pp}", "policy_uds": f"unix:{psock}",
               "replay_tcp": f"http://127.0.0.1:{rp}", "replay_uds": f"unix:{rsock}"}
        for _ in range(a.load):
            procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))
        results = []
        t0 = time.monotonic()
        with ThreadPoolExecutor(a.parallel) as pool:
            futs = [pool.submit(run_one, i, kinds[i % len(kinds)], cfg, a) for i in range(a.runs)]
            for f in futs:
                r = f.result()
                results.append(r)
                print(json.dumps(r), flush=True)
        elapsed = time.monotonic() - t0
    finally:
        for q in procs:
            q.terminate()
        for q in procs:
            try:
                q.wait(timeout=10)
            except subprocess.TimeoutExpired:
                q.kill()
        shutil.rmtree(work, ignore_errors=True)

    summary = {"runs": len(results), "seconds": round(elapsed, 1), "parallel": a.parallel, "load": a.load,
               "by_kind": {}}
    for k in kinds:
        rs = [r for r in results if r["kind"] == k]
        lags = sorted(r["exit_lag_s"] for r in rs if r["exit_lag_s"] is not None)
        summary["by_kind"][k] = {
            "runs": len(rs),
            "exited": sum(1 for r in rs if not r["hung"] and not r["failed"]),
            "passed": sum(1 for r in rs if not r["hung"] and not r["failed"] and r["exit_lag_s"] <= a.max_exit_lag_s),
            "failed": sum(1 for r in rs if r["failed"]),
            "hung": sum(1 for r in rs if r["hung"]),
            "exit_lag_p50_s": lags[len(lags) // 2] if lags else None,
            "exit_lag_max_s": lags[-1] if lags else None,
            "slow_exits": sum(1 for x in lags if x > a.max_exit_lag_s),
        }
    tot = {key: sum(v[key] for v in summary["by_kind"].values()) for key in ("passed", "exited", "failed", "hung", "slow_exits")}
    summary.update(tot)
    with open(os.path.join(a.out, "report.json"), "w") as f:
        json.dump({"summary": summary, "runs": results}, f, indent=1)
    print(json.dumps({"summary": summary, "report": os.path.join(a.out, "report.json")}), flush=True)
    print(f"exit-stress: {tot['hung']} hung, {tot['failed']} exited with an error, "
          f"{tot['slow_exits']} exited more than {a.max_exit_lag_s} s after their last output")
    print(f"exit-stress: {tot['passed']} passed, {len(results) - tot['passed']} failed")
    return 0 if tot["failed"] == tot["hung"] == tot["slow_exits"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
