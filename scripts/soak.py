#!/usr/bin/env python3
"""A seeded chaos soak of the whole cluster: `maxent up` on Pendulum-v1 while a random process
(an actor, the learner, replay, and with --irl the reward learner) is SIGKILLed every 30-90 s.

    python3 scripts/soak.py                          # 30 minutes (the long run)
    python3 scripts/soak.py --duration 180 --steps 14000 --kill-min 8 --kill-max 20 \
        --min-kills 3 --min-return -300                 # CI (scripts/test.sh): 1-3 minutes

Kills happen during the first --duration seconds (never once the run has all its env steps,
when `up` is shutting down); `up` then finishes its --steps. Fewer than --min-kills kills (the
run outpaced them: raise --steps or shorten --kill-min/--kill-max) fail the soak. Afterwards it checks, and reports
as a table (also report.md and report.json in --out):

- exactly once: replay's data dir (`maxent replay --inspect`) holds no transition twice, at
  least as many transitions as the actors were acknowledged (each actor's acked counter,
  scraped every second, summed over its incarnations: a lower bound), and an entry per actor
  producer;
- the learner: after each of its kills it resumed at or after its last checkpoint (it had
  logged U updates; it checkpoints every 1000, so it resumes at >= 1000 * floor(U / 1000));
- memory: the RSS of each process's last incarnation, after a warm-up, does not grow by more
  than 50% (and 64 MiB) over its life;
- disk: old log segments and snapshots were pruned (<= 4 segments, <= 3 snapshot files);
- learning: the final evaluation reaches --min-return (-200: Pendulum-v1 solved).

Exit status 0 only when every check passes. Uses only the standard library.
"""

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def parse_args():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "maxent"))
    p.add_argument("--duration", type=float, default=1800, help="seconds during which processes are killed")
    p.add_argument("--steps", type=int, default=None,
                   help="env steps of the run (default: 200 per second of --duration, about "
                        "what a 2-core machine runs, so that the run lasts about as long as the kills)")
    p.add_argument("--actors", type=int, default=2)
    p.add_argument("--seed", type=int, default=0, help="seeds the kills and the run")
    p.add_argument("--kill-min", type=float, default=30)
    p.add_argument("--kill-max", type=float, default=90)
    p.add_argument("--min-kills", type=int, default=1,
                   help="fail unless at least this many kills happened (a run that ends before them tests nothing)")
    p.add_argument("--irl", default=None, help="expert demos: run the IRL stage and kill the reward learner too")
    p.add_argument("--min-return", type=float, default=-200.0)
    p.add_argument("--warmup", type=float, default=60, help="seconds of a process's life before its RSS counts")
    p.add_argument("--out", default=None, help="report and run dir (default: /tmp/maxent-soak-SEED-TIME)")
    return p.parse_args()


def rss_kib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def scrape(url, names):
    """The named counters/gauges of a Prometheus endpoint (summed over label sets)."""
    try:
        with urllib.request.urlopen(url, timeout=1) as r:
            text = r.read().decode()
    except Exception:
        return None
    out = {}
    for line in text.splitlines():
        if line.startswith("#"):
            continue
        m = re.match(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{[^}]*\})?\s+(\S+)", line)
        if m and m.group(1) in names:
            out[m.group(1)] = out.get(m.group(1), 0.0) + float(m.group(3))
    return out


def read_json(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def learner_records(run):
    recs = []
    try:
        with open(os.path.join(run, "learner", "metrics.jsonl")) as f:
            for line in f:
                try:
                    recs.append(json.loads(line))
                except ValueError:
                    pass  # a line being written
    except OSError:
        pass
    return recs


def du(path):
    total = 0
    for dirpath, _, files in os.walk(path):
        for name in files:
            try:
                total += os.lstat(os.path.join(dirpath, name)).st_size
            except OSError:
                pass
    return total


def mib(kib_or_bytes, unit_kib=True):
    return f"{kib_or_bytes / 1024:.1f}" if unit_kib else f"{kib_or_bytes / 2**20:.1f}"


def main():
    a = parse_args()
    steps = a.steps or int(200 * a.duration)
    out = a.out or f"/tmp/maxent-soak-{a.seed}-{int(time.time())}"
    run = os.path.join(out, "run")
    if os.path.exists(run):
        shutil.rmtree(run)  # a run dir left by an earlier soak would be continued by `up`
    os.makedirs(out, exist_ok=True)
    rng = random.Random(a.seed)
    cmd = [a.bin, "up", "--env", "Pendulum-v1", "--actors", str(a.actors), "--steps", str(steps),
           "--seed", str(a.seed), "--json", "--out", run, "--max-restarts", "1000"]
    if a.irl:
        cmd += ["--irl", a.irl]
    print(f"[soak] {' '.join(cmd)}", file=sys.stderr)
    up_out = open(os.path.join(out, "up.stdout"), "w")
    up_err = open(os.path.join(out, "up.log"), "w")
    up = subprocess.Popen(cmd, stdout=up_out, stderr=up_err)
    t0 = time.time()
    next_kill = t0 + rng.uniform(a.kill_min, a.kill_max)
    kills = []  # (t, name, pid, extra)
    acked = {}  # (name, pid) -> last acked seen
    dup_acks = {}  # (name, pid) -> last duplicate acks seen
    replay_dups = {}  # pid -> duplicate inserts replay recognised
    rss = {}  # (name, pid) -> [(t, kib)]
    learner_kills = []  # logged updates at each learner kill
    inserted = 0
    deadline = t0 + a.duration + max(600, a.duration)
    last_progress = 0
    try:
        while up.poll() is None:
            now = time.time()
            if now > deadline:
                print("[soak] the run did not finish in time; stopping it", file=sys.stderr)
                up.send_signal(signal.SIGTERM)
                up.wait(timeout=120)
                break
            procs = read_json(os.path.join(run, "procs.json"))
            if procs:
                pids = {n: p for n, p in procs.get("pids", {}).items() if p}
                metrics = procs.get("metrics", {})
                for name, pid in pids.items():
                    k = rss_kib(pid)
                    if k is not None:
                        rss.setdefault((name, pid), []).append((now - t0, k))
                    url = metrics.get(name)
                    if not url:
                        continue
                    if name.startswith("actor"):
                        m = scrape(url, {"maxent_actor_acked_transitions_total", "maxent_actor_duplicate_acks_total"})
                        if m:
                            acked[(name, pid)] = m.get("maxent_actor_acked_transitions_total", 0)
                            dup_acks[(name, pid)] = m.get("maxent_actor_duplicate_acks_total", 0)
                    elif name == "replay":
                        m = scrape(url, {"maxent_replay_inserted_total", "maxent_replay_duplicate_inserts_total"})
                        if m:
                            inserted = m.get("maxent_replay_inserted_total", inserted)
                            replay_dups[pid] = m.get("maxent_replay_duplicate_inserts_total", 0)
                if now >= next_kill and now - t0 < a.duration and inserted < steps and pids:
                    candidates = sorted(n for n in pids if n.startswith("actor") or n in ("learner", "replay", "reward"))
                    name = rng.choice(candidates)
                    pid = pids[name]
                    extra = ""
                    if name == "learner":
                        logged = max((r.get("updates", 0) for r in learner_records(run) if r.get("kind") == "learner"), default=0)
                        learner_kills.append(logged)
                        extra = f"logged {logged} updates"
                    try:
                        os.kill(pid, signal.SIGKILL)
                        kills.append((round(now - t0, 1), name, pid, extra))
                        print(f"[soak] {now - t0:7.1f}s SIGKILL {name} (pid {pid}) {extra}", file=sys.stderr)
                    except ProcessLookupError:
                        pass
                    next_kill = now + rng.uniform(a.kill_min, a.kill_max)
            if now - last_progress >= 30:
                last_progress = now
                print(f"[soak] {now - t0:7.1f}s inserted {int(inserted)}/{steps}, kills {len(kills)}", file=sys.stderr)
            time.sleep(1)
    finally:
        if up.poll() is None:
            up.kill()
        up_out.close()
        up_err.close()
    wall = time.time() - t0

    checks = []  # (name, ok, detail)
    summary = None
    try:
        with open(os.path.join(out, "up.stdout")) as f:
            lines = [line for line in f.read().splitlines() if line.strip()]
        summary = json.loads(lines[-1]) if lines else None
    except (OSError, ValueError):
        summary = None
    checks.append(("up finished", up.returncode == 0 and summary is not None, f"exit {up.returncode}"))
    checks.append(("processes were killed", len(kills) >= a.min_kills,
                   f"{len(kills)} kills >= {a.min_kills} in a run of {wall:.0f} s (kills every "
                   f"{a.kill_min:g}-{a.kill_max:g} s, stopped once all {steps} steps were in)"))

    inspect = None
    r = subprocess.run([a.bin, "replay", "--inspect", "--env", "Pendulum-v1", "--data-dir", os.path.join(run, "replay")],
                       capture_output=True, text=True)
    if r.returncode == 0:
        inspect = json.loads(r.stdout.strip().splitlines()[-1])
    else:
        checks.append(("replay inspect", False, r.stderr.strip()[-300:]))
    acked_total = int(sum(acked.values()))
    present = repeated = producers = 0
    if inspect:
        t = inspect["tables"][0]
        present, repeated, producers = t["inserted"], t["repeated_rows"], len(t["producers"])
        checks.append(("no transition held twice", repeated == 0, f"{repeated} repeated rows of {t['size']}"))
        checks.append(("every acknowledged transition present", present >= acked_total,
                       f"present {present} >= acked {acked_total}"))
        # Per actor: `up` gives actor i the id i, which tags its transitions.
        held_by = t.get("by_actor", {})
        for i in range(a.actors):
            mine = int(sum(v for (n, _), v in acked.items() if n == f"actor{i}"))
            have = int(held_by.get(str(i), 0))
            checks.append((f"actor{i}: acknowledged transitions present", have >= mine,
                           f"present {have} >= acked {mine}"))
        checks.append(("a producer entry per actor", producers >= a.actors, f"{producers} producers"))
        checks.append(("old log segments pruned", inspect["wal_files"] <= 4, f"{inspect['wal_files']} segments, {mib(inspect['wal_bytes'], False)} MiB"))
        checks.append(("old snapshots pruned", inspect["snapshot_files"] <= 3, f"{inspect['snapshot_files']} files, {mib(inspect['snapshot_bytes'], False)} MiB"))

    resumes = [r for r in learner_records(run) if r.get("kind") == "resume"]
    for i, logged in enumerate(learner_kills):
        if i >= len(resumes):
            checks.append((f"learner kill {i + 1}: resumed", False, f"no resume record (had logged {logged})"))
            continue
        at = resumes[i].get("updates", 0)
        floor = logged // 1000 * 1000
        checks.append((f"learner kill {i + 1}: resumed from its checkpoint", at >= floor,
                       f"resumed at {at}, had logged {logged} (checkpoint >= {floor})"))

    mem_rows = []
    by_name = {}
    for (name, pid), samples in rss.items():
        by_name.setdefault(name, []).append((samples[0][0], pid, samples))
    for name in sorted(by_name):
        incarnations = sorted(by_name[name])
        _, pid, samples = incarnations[-1]
        born = samples[0][0]
        warm = [s for s in samples if s[0] - born >= a.warmup] or samples[-1:]
        start, end = warm[0][1], samples[-1][1]
        peak = max(k for _, k in samples)
        life = samples[-1][0] - born
        grew = end - start
        ok = life < 2 * a.warmup or not (grew > 0.5 * start and grew > 64 * 1024)
        mem_rows.append((name, len(incarnations), pid, life, start, end, peak))
        checks.append((f"{name}: RSS bounded", ok, f"{mib(start)} -> {mib(end)} MiB over {life:.0f} s (peak {mib(peak)})"))

    ret = summary.get("eval_return_mean") if summary else None
    checks.append(("final evaluation", ret is not None and ret >= a.min_return, f"{ret} >= {a.min_return}"))
    run_bytes = du(run)

    kill_counts = {}
    for _, name, _, _ in kills:
        k = "actor" if name.startswith("actor") else name
        kill_counts[k] = kill_counts.get(k, 0) + 1
    rep = []
    rep.append(f"# maxent chaos soak: seed {a.seed}, {a.actors} actors, {steps} env steps, kills for {a.duration:.0f} s")
    rep.append("")
    rep.append(f"Wall time {wall:.0f} s; CPU: {cpu_flags()}")
    rep.append("")
    rep.append("| kills | " + " | ".join(f"{k}: {v}" for k, v in sorted(kill_counts.items())) + f" | total {len(kills)} |")
    rep.append("|---|" + "---|" * (len(kill_counts) + 1))
    rep.append("")
    rep.append("| transitions | count |")
    rep.append("|---|---|")
    rep.append(f"| acknowledged to actors (lower bound) | {acked_total} |")
    rep.append(f"| present in replay | {present} |")
    rep.append(f"| held twice | {repeated} |")
    rep.append(f"| resends recognised as duplicates (actors / replay) | {int(sum(dup_acks.values()))} / {int(sum(replay_dups.values()))} |")
    rep.append(f"| producers remembered | {producers} |")
    rep.append("")
    rep.append("| process | incarnations | life of the last (s) | RSS after warm-up (MiB) | RSS at end | peak |")
    rep.append("|---|---|---|---|---|---|")
    for name, n, _, life, start, end, peak in mem_rows:
        rep.append(f"| {name} | {n} | {life:.0f} | {mib(start)} | {mib(end)} | {mib(peak)} |")
    rep.append("")
    if inspect:
        rep.append(f"Disk: run dir {mib(run_bytes, False)} MiB; replay log {inspect['wal_files']} segments "
                   f"({mib(inspect['wal_bytes'], False)} MiB), snapshots {inspect['snapshot_files']} files "
                   f"({mib(inspect['snapshot_bytes'], False)} MiB)")
    if summary:
        rep.append(f"Run: eval return {ret}, updates {summary.get('updates')}, restarts: actors "
                   f"{summary.get('actor_restarts')}, learner {summary.get('learner_restarts')}, replay {summary.get('replay_restarts')}")
    rep.append("")
    rep.append("| check | result | detail |")
    rep.append("|---|---|---|")
    for name, ok, detail in checks:
        rep.append(f"| {name} | {'pass' if ok else 'FAIL'} | {detail} |")
    rep.append("")
    rep.append("Kills: " + ", ".join(f"{t}s {n}" for t, n, _, _ in kills))
    text = "\n".join(rep)
    print(text)
    with open(os.path.join(out, "report.md"), "w") as f:
        f.write(text + "\n")
    with open(os.path.join(out, "report.json"), "w") as f:
        json.dump({"kills": kills, "checks": checks, "summary": summary, "inspect": inspect,
                   "acked": acked_total, "wall_s": wall}, f, indent=1)
    ok = all(c[1] for c in checks)
    print(f"[soak] {'passed' if ok else 'FAILED'}; report in {out}/report.md", file=sys.stderr)
    return 0 if ok else 1


def cpu_flags():
    try:
        with open("/proc/cpuinfo") as f:
            flags = next(line for line in f if line.startswith("flags")).split()
        have = [x for x in ("avx2", "fma", "avx512f") if x in flags]
        return f"{os.cpu_count()} cores, " + "+".join(have)
    except (OSError, StopIteration):
        return "unknown"


if __name__ == "__main__":
    sys.exit(main())
