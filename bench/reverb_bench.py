"""Reverb (dm-reverb) insert/sample throughput for Pendulum-sized transitions, for comparison
with `maxent bench replay`.

Run with the venv that bench/compare_reverb.sh makes (dm-reverb 0.14.0 + tensorflow-cpu 2.15.1):

    bench/.venv/reverb-venv/bin/python bench/reverb_bench.py [--seconds 3] [--writers 1,4]

What it measures, all against one reverb.Server in a child process, reached over gRPC on
localhost (its table: uniform sampler, FIFO remover, max_size --table-size, MinSize(1)):

* insert: N writer threads, each with its own reverb.Client and TrajectoryWriter, write one
  item per transition the way Acme's transition adder does: append the step, create one item
  that references it, then flush(block_until_num_items=--max-in-flight) so that at most that
  many items are pending. p50/p99 are over those per-transition calls; transitions_per_s
  counts items over the wall time including the final full flush.
* sample: the table is topped up to --table-size items, then batches of --sample-batch are
  read through the Acme-like path (as Acme's make_reverb_dataset builds it: --dataset-workers
  reverb.TrajectoryDataset.from_table_signature readers, each .batch(drop_remainder=True),
  interleaved in parallel, then .prefetch, iterated as numpy) and, as a second line,
  through the plain Python client.sample(). p50/p99 are per batch.

Transition: observation float32[3], action float32[1], reward float32[], discount float32[],
next_observation float32[3]. Prints one JSON line per measurement on stdout; progress on stderr.
"""

import argparse
import json
import os
import subprocess
import sys
import threading
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np  # noqa: E402
import reverb  # noqa: E402
import tensorflow as tf  # noqa: E402

TABLE = "transitions"
FIELDS = {
    "observation": (3,),
    "action": (1,),
    "reward": (),
    "discount": (),
    "next_observation": (3,),
}


def log(msg):
    print(f"[reverb_bench] {msg}", file=sys.stderr, flush=True)


def signature():
    return {k: tf.TensorSpec(shape, tf.float32, name=k) for k, shape in FIELDS.items()}


def make_steps(n, seed):
    """Pre-built transitions so that the timed loop measures Reverb, not numpy."""
    rng = np.random.default_rng(seed)
    return [
        {k: rng.standard_normal(shape).astype(np.float32) for k, shape in FIELDS.items()}
        for _ in range(n)
    ]


def percentiles_us(durations_ns):
    if not durations_ns:
        return None, None
    arr = np.asarray(durations_ns, dtype=np.float64) / 1e3
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))


def table_size(client):
    return int(client.server_info()[TABLE].current_size)


def insert_one(writer, step, max_in_flight):
    writer.append(step)
    traj = {k: writer.history[k][-1] for k in FIELDS}
    writer.create_item(TABLE, priority=1.0, trajectory=traj)
    writer.flush(block_until_num_items=max_in_flight)


def run_writers(address, n_writers, seconds, max_in_flight, record_latency, stop_at_items=None):
    """Runs n_writers threads for `seconds` (or until stop_at_items in total); returns
    (items, elapsed_s, per-call durations in ns)."""
    steps = make_steps(512, seed=n_writers)
    barrier = threading.Barrier(n_writers + 1)
    counts = [0] * n_writers
    durations = [[] for _ in range(n_writers)]
    errors = []
    deadline = [0.0]
    per_thread_cap = None if stop_at_items is None else -(-stop_at_items // n_writers)

    def worker(i):
        try:
            client = reverb.Client(address)
            writer = client.trajectory_writer(num_keep_alive_refs=2)
            # Warm the writer (signature fetch, stream setup) outside the timed window.
            insert_one(writer, steps[0], 0)
            barrier.wait()
            n = 0
            mine = durations[i]
            while time.perf_counter() < deadline[0]:
                if per_thread_cap is not None and n >= per_thread_cap:
                    break
                t0 = time.perf_counter_ns()
                insert_one(writer, steps[n % len(steps)], max_in_flight)
                if record_latency:
                    mine.append(time.perf_counter_ns() - t0)
                n += 1
            writer.flush()
            writer.close()
            counts[i] = n
        except Exception as e:  # surfaced after join
            errors.append(repr(e))
            try:
                barrier.abort()
            except Exception:
                pass

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(n_writers)]
    for t in threads:
        t.start()
    # The deadline is set before the barrier releases the writers, so none can read it unset.
    t_start = time.perf_counter()
    deadline[0] = t_start + seconds
    barrier.wait()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - t_start
    if errors:
        raise RuntimeError("writer thread failed: " + "; ".join(errors))
    return sum(counts), elapsed, [d for ds in durations for d in ds]


def bench_insert(address, n_writers, seconds, max_in_flight):
    items, elapsed, durs = run_writers(address, n_writers, seconds, max_in_flight, True)
    p50, p99 = percentiles_us(durs)
    return {
        "system": "reverb",
        "op": "insert",
        "writers": n_writers,
        "transitions_per_s": items / elapsed,
        "p50_us": p50,
        "p99_us": p99,
        "calls": items,
        "batch": 1,
        "max_in_flight": max_in_flight,
        "transport": "grpc",
    }


def fill(client, address, target, max_seconds):
    """Tops the table up to `target` items, untimed. Uses a StructuredWriter (the item per
    appended step is made in C++), because the per-transition Python path above would take
    minutes for 1M items on this machine."""
    have = table_size(client)
    need = target - have
    if need <= 0:
        return
    log(f"topping the table up from {have} to {target} items (fill, not timed)")
    from reverb import structured_writer as sw

    config = sw.create_config(
        pattern=sw.pattern_from_transform(
            {k: None for k in FIELDS}, lambda ref: {k: ref[k][-1] for k in FIELDS}
        ),
        table=TABLE,
    )
    steps = make_steps(1024, seed=7)
    writer = client.structured_writer([config])
    t0 = time.perf_counter()
    n = 0
    while n < need and time.perf_counter() - t0 < max_seconds:
        writer.append(steps[n % len(steps)])
        n += 1
        if n % 40 == 0:  # a full flush every 40 keeps Reverb from warning of pending items
            writer.flush()
    writer.flush()
    elapsed = time.perf_counter() - t0
    size = table_size(client)
    log(f"fill wrote {n} items in {elapsed:.1f}s ({n / elapsed:.0f}/s); table now {size}")
    if size < target:
        log(f"fill stopped at its {max_seconds}s cap: sampling from {size} items, not {target}")


def make_dataset(address, batch, workers, prefetch):
    """Shaped like Acme's make_reverb_dataset: `workers` TrajectoryDatasets, each batched,
    interleaved in parallel, then a prefetch."""
    def one(_):
        ds = reverb.TrajectoryDataset.from_table_signature(
            server_address=address,
            table=TABLE,
            max_in_flight_samples_per_worker=2 * batch,
        )
        return ds.batch(batch, drop_remainder=True)

    ds = tf.data.Dataset.range(workers).interleave(
        one, cycle_length=workers, num_parallel_calls=workers, deterministic=False
    )
    return ds.prefetch(prefetch) if prefetch else ds


def bench_sample_dataset(client, address, batch, seconds, workers, prefetch):
    it = make_dataset(address, batch, workers, prefetch).as_numpy_iterator()
    for _ in range(20):  # warm-up: graph building, streams, prefetch buffer
        next(it)
    durs = []
    t_start = time.perf_counter()
    end = t_start + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter_ns()
        sample = next(it)
        durs.append(time.perf_counter_ns() - t0)
    elapsed = time.perf_counter() - t_start
    assert sample.data["observation"].shape == (batch, 3), sample.data["observation"].shape
    p50, p99 = percentiles_us(durs)
    return {
        "system": "reverb",
        "op": "sample",
        "path": "tf_dataset",
        "dataset_workers": workers,
        "prefetch": prefetch,
        "writers": 1,
        "transitions_per_s": len(durs) * batch / elapsed,
        "p50_us": p50,
        "p99_us": p99,
        "calls": len(durs),
        "batch": batch,
        "table_size": table_size(client),
        "transport": "grpc",
    }


def bench_sample_client(client, batch, seconds):
    def one_batch():
        got = list(client.sample(TABLE, num_samples=batch, emit_timesteps=False))
        assert len(got) == batch
        return got

    for _ in range(3):
        one_batch()
    durs = []
    t_start = time.perf_counter()
    end = t_start + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter_ns()
        one_batch()
        durs.append(time.perf_counter_ns() - t0)
    elapsed = time.perf_counter() - t_start
    p50, p99 = percentiles_us(durs)
    return {
        "system": "reverb",
        "op": "sample",
        "path": "client_sample",
        "writers": 1,
        "transitions_per_s": len(durs) * batch / elapsed,
        "p50_us": p50,
        "p99_us": p99,
        "calls": len(durs),
        "batch": batch,
        "table_size": table_size(client),
        "transport": "grpc",
    }


def make_server(max_size):
    return reverb.Server(
        tables=[
            reverb.Table(
                name=TABLE,
                sampler=reverb.selectors.Uniform(),
                remover=reverb.selectors.Fifo(),
                max_size=max_size,
                rate_limiter=reverb.rate_limiters.MinSize(1),
                signature=signature(),
            )
        ]
    )


def serve(max_size):
    """Child-process mode: run the server, print its port, stop when stdin closes."""
    server = make_server(max_size)
    print(server.port, flush=True)
    sys.stdin.read()
    server.stop()


class ServerProcess:
    """The server runs in its own process, as Acme runs replay apart from actors and learner.
    (In one process Reverb's samplers skip gRPC and read the table directly.)"""

    def __init__(self, proc, port):
        self.proc = proc
        self.port = port

    def stop(self):
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def start_server_process(max_size):
    proc = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--serve", "--table-size", str(max_size)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()
    if not line.strip().isdigit():
        proc.kill()
        raise RuntimeError(f"reverb server process did not report a port (got {line!r})")
    return ServerProcess(proc, int(line))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="seconds per measurement")
    ap.add_argument("--writers", default="1,4", help="writer thread counts for inserts")
    ap.add_argument("--max-in-flight", type=int, default=5,
                    help="items each writer may leave unconfirmed (flush(block_until_num_items))")
    ap.add_argument("--sample-batch", type=int, default=256)
    ap.add_argument("--table-size", type=int, default=1_000_000,
                    help="items in the table before sampling (also the table's max_size)")
    ap.add_argument("--fill-seconds", type=float, default=240.0,
                    help="cap on the untimed fill before sampling")
    ap.add_argument("--dataset-workers", type=int, default=12,
                    help="TrajectoryDatasets interleaved in the tf.data sampling path "
                         "(12 is Acme's make_reverb_dataset default)")
    ap.add_argument("--prefetch", type=int, default=4,
                    help="batches prefetched after the interleave (0: none)")
    ap.add_argument("--no-client-sample", action="store_true",
                    help="skip the plain client.sample() measurement")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.serve:
        serve(args.table_size)
        return

    server = start_server_process(args.table_size)
    address = f"localhost:{server.port}"
    client = reverb.Client(address)
    log(f"reverb server (pid {server.proc.pid}) on {address}; tensorflow {tf.__version__}")

    for w in [int(x) for x in args.writers.split(",") if x]:
        print(json.dumps(bench_insert(address, w, args.seconds, args.max_in_flight)), flush=True)

    fill(client, address, args.table_size, args.fill_seconds)
    print(json.dumps(bench_sample_dataset(client, address, args.sample_batch, args.seconds,
                                          args.dataset_workers, args.prefetch)), flush=True)
    if not args.no_client_sample:
        print(json.dumps(bench_sample_client(client, args.sample_batch, args.seconds)),
              flush=True)
    server.stop()


if __name__ == "__main__":
    main()
