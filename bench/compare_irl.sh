#!/usr/bin/env bash
# Inverse RL side by side: `maxent up --irl` against the imitation library's AIRL
# (HumanCompatibleAI/imitation 1.0.1, bench/imitation_airl.py) on the same expert demonstrations,
# the same Gymnasium env, the same env-step budget and seeds, scored on the env's true reward
# (which neither learner sees) with the same normalization, (return − random) / (expert − random):
# the expert and random returns of maxent's summary (`irl.expert_return`: the demos' mean episode
# return; `irl.random_return`: uniform actions on maxent's evaluation episodes) are handed to
# imitation_airl.py, and both evaluate 10 deterministic episodes reset from the same seeds
# (seed + 1,000,003 + i) every EVAL_EVERY env steps. imitation trains in whole AIRL rounds (8192
# env steps for its tuned HalfCheetah PPO setting), so its evaluations and its last step fall on
# the round boundaries closest to the multiples of EVAL_EVERY and to STEPS (303,104 for 300k);
# the table puts each evaluation in the column of the nearest multiple.
#
# What is compared: maxent's off-policy adversarial IRL (its SAC learner on the reward learner's
# reward, the env's embedded preset, `--actors 2`) against imitation's AIRL with its generator
# GEN: `ppo`, imitation's tuned benchmark hyperparameters for the env family
# (src/imitation/scripts/config/tuned_hps/airl_seals_*_best_hp_eval.json, tuned on seals' envs
# for 1e7 steps: far more than STEPS), or `sac`, SB3's SAC with maxent's MuJoCo SAC settings
# (no tuned AIRL+SAC setting exists; see bench/imitation_airl.py). imitation runs in one process
# with one torch thread (8 PPO envs stepped in-process); maxent runs its cluster (learner,
# replay, reward learner, 2 actors, env hosts) on both cores, so wall-clock seconds compare
# whole systems on this machine, not per-core efficiency.
#
# Hours on 2 cores: a maxent `up --irl` run of 300k HalfCheetah steps took 16-17 min on a
# 2-vCPU AVX-512 EPYC (bench/README.md); imitation's runs are not measured yet. Run it alone:
# anything else on the machine skews both the learning (maxent's actors and learner run
# concurrently) and the wall-clock column.
#
# Run from anywhere:
#   bash bench/compare_irl.sh                      # HalfCheetah-v5, seeds 1 2 3, 300k, imitation PPO
#   GEN=sac SYSTEMS=imitation bash bench/compare_irl.sh   # only imitation, reusing maxent's summaries
# Knobs (environment): ENVS ("HalfCheetah-v5"), SEEDS ("1 2 3"), STEPS (300000), DEMOS_DIR
#   (runs/irl-mujoco: the demos are $DEMOS_DIR/$ENV/demos.safetensors, made by
#   scripts/irl-mujoco.sh), GEN (ppo | sac), EVAL_EVERY (25000), SYSTEMS ("maxent imitation"),
#   ACTORS (2), MAXENT (target/release/maxent), MAXENT_EXTRA (more `up` flags, e.g.
#   "--irl-grad-penalty 0"), OUT (runs/compare-irl).
# imitation takes the normalization of the maxent run just before it (keep maxent first in
# SYSTEMS); with SYSTEMS=imitation, of an earlier maxent run's summary in $OUT when there is one, else imitation_airl.py computes it itself (the demos' mean return; its own
# uniform-random episodes on the same seeds) and says so in its JSON lines.
#
# Output: $OUT/results.jsonl (emptied first) and stdout get one JSON line per evaluation
# ({"system", "kind": "eval", "gen", "env", "seed", "step", "return_mean", "normalized",
# "wall_s", ...}) and one per finished run ({"kind": "run", "wall_s"}, the run's whole process
# time measured here); then a table per env ($OUT/table.txt): per system and seed the
# normalized return at each evaluation and at the end, and the run's wall-clock seconds, with
# the mean over seeds. Logs: $OUT/maxent-ENV-sS.log (maxent's stderr; its run directory is
# $OUT/maxent-ENV-sS), $OUT/imitation-GEN-ENV-sS.log and imitation's CSV logs (disc loss and
# accuracy, generator stats) in $OUT/imitation-GEN-ENV-sS/.
#
# Venvs: bench/.venv-irl holds bench/requirements-irl.txt (bench/.venv's pinned torch, SB3,
# gymnasium and mujoco plus imitation, tqdm and safetensors), installed here like bench/venv.sh
# installs bench/.venv (`pip install --no-deps -r`, redone only when the requirements change;
# the first time downloads ~2.5 GB). maxent's env hosts use clients/python/.venv
# (clients/python/setup-venv.sh, run here) through MAXENT_PYTHON.
set -euo pipefail
cd "$(dirname "$0")/.."
ENVS="${ENVS:-HalfCheetah-v5}"
SEEDS="${SEEDS:-1 2 3}"
STEPS="${STEPS:-300000}"
DEMOS_DIR="${DEMOS_DIR:-runs/irl-mujoco}"
GEN="${GEN:-ppo}"
EVAL_EVERY="${EVAL_EVERY:-25000}"
SYSTEMS="${SYSTEMS:-maxent imitation}"
ACTORS="${ACTORS:-2}"
MAXENT="${MAXENT:-target/release/maxent}"
OUT="${OUT:-runs/compare-irl}"
read -r -a maxent_extra <<< "${MAXENT_EXTRA:-}"
log() { echo "[compare_irl] $*" >&2; }
case "$GEN" in ppo | sac) ;; *) log "GEN must be ppo or sac, not $GEN"; exit 2 ;; esac

# bench/.venv-irl, in bench/venv.sh's way; the stamp is both requirement files, since the
# first includes the second.
VENV=bench/.venv-irl
REQ=bench/requirements-irl.txt
STAMP="$VENV/.installed-requirements"
want="$(cat "$REQ" bench/requirements-sb3.txt)"
if [ ! -x "$VENV/bin/python" ]; then
  log "creating $VENV"
  python3 -m venv "$VENV"
  # The repository's .gitignore lists bench/.venv, not this one: keep it out of `git status`.
  echo '*' > "$VENV/.gitignore"
fi
if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$want" ]; then
  log "installing $REQ into $VENV (the first time downloads ~2.5 GB)"
  "$VENV/bin/pip" install --disable-pip-version-check --no-deps -r "$REQ" >&2
  printf '%s' "$want" > "$STAMP"
fi
PY="$VENV/bin/python"
if ! versions="$("$PY" bench/imitation_airl.py --check-imports 2>&1)"; then
  echo "$versions" >&2
  log "$VENV does not import what bench/imitation_airl.py needs; delete it and rerun"
  exit 1
fi
log "imitation venv: $versions"

if [[ " $SYSTEMS " == *" maxent "* ]]; then
  bash clients/python/setup-venv.sh
  export MAXENT_PYTHON="$PWD/clients/python/.venv/bin/python"
  [ -x "$MAXENT" ] || cargo build --release -p maxent-cli >&2
fi

mkdir -p "$OUT"
RESULTS="$OUT/results.jsonl"
: > "$RESULTS"

for env in $ENVS; do
  demos="$DEMOS_DIR/$env/demos.safetensors"
  if [ ! -f "$demos" ]; then
    log "no $demos: make it with ENVS=$env bash scripts/irl-mujoco.sh (or set DEMOS_DIR)"
    exit 1
  fi
  log "$env demos $demos sha256 $(sha256sum "$demos" | cut -d' ' -f1)"
  for seed in $SEEDS; do
    summary="$OUT/maxent-$env-s$seed.summary.json"
    for sys in $SYSTEMS; do
      case "$sys" in
        maxent)
          dir="$OUT/maxent-$env-s$seed"
          rm -rf "$dir" "$summary"
          log "maxent up --env gym:$env --actors $ACTORS --steps $STEPS --seed $seed --irl $demos"
          t0=$(date +%s)
          if "$MAXENT" up --env "gym:$env" --actors "$ACTORS" --steps "$STEPS" --seed "$seed" \
            --irl "$demos" --eval-every "$EVAL_EVERY" "${maxent_extra[@]}" --json --out "$dir" \
            > "$summary.tmp" 2> "$dir.log"; then
            tail -n1 "$summary.tmp" > "$summary"
          else
            log "maxent failed for $env seed $seed (see $dir.log); going on"
          fi
          rm -f "$summary.tmp"
          wall=$(( $(date +%s) - t0 ))
          # Its curve: the learner's eval records (env steps from replay, wall from the
          # learner's start), normalized with the summary's expert and random returns.
          "$PY" - "$dir" "$summary" "$env" "$seed" "$wall" <<'PYEOF' | tee -a "$RESULTS"
import json, os, sys
d, summary, env, seed, wall = sys.argv[1:]
s = {}
if os.path.exists(summary):
    try:
        s = json.loads(open(summary).read().strip().splitlines()[-1])
    except (ValueError, IndexError):
        s = {}
irl = s.get("irl") or {}
exp, rnd = irl.get("expert_return"), irl.get("random_return")
def norm(m):
    if None in (m, exp, rnd) or exp == rnd:
        return None
    return (m - rnd) / (exp - rnd)
path = os.path.join(d, "learner", "metrics.jsonl")
for line in open(path) if os.path.exists(path) else []:
    r = json.loads(line)
    if r.get("kind") == "eval":
        m = r.get("eval_return_mean")
        print(json.dumps({"system": "maxent", "kind": "eval", "gen": "sac", "env": env,
                          "seed": int(seed), "step": r.get("step"), "return_mean": m,
                          "return_std": r.get("eval_return_std"),
                          "length_mean": r.get("eval_length_mean"), "normalized": norm(m),
                          "expert_return": exp, "random_return": rnd,
                          "wall_s": r.get("wall_s"), "final": r.get("final")}))
print(json.dumps({"system": "maxent", "kind": "run", "gen": "sac", "env": env, "seed": int(seed),
                  "wall_s": float(wall), "ok": bool(irl),
                  "normalized_final": irl.get("normalized_return"),
                  "eval_return_mean": s.get("eval_return_mean"),
                  "expert_return": exp, "random_return": rnd}))
PYEOF
          ;;
        imitation)
          name="$OUT/imitation-$GEN-$env-s$seed"
          rm -rf "$name"
          norm_args=()
          exp="" rnd=""
          if [ -f "$summary" ]; then
            read -r exp rnd < <("$PY" -c '
import json, sys
irl = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1]).get("irl") or {}
e, r = irl.get("expert_return"), irl.get("random_return")
print(e if e is not None else "", r if r is not None else "")' "$summary" 2>/dev/null) || true
            if [ -n "${exp:-}" ] && [ -n "${rnd:-}" ]; then
              norm_args=(--expert-return "$exp" --random-return "$rnd")
            fi
          fi
          if [ ${#norm_args[@]} -eq 0 ]; then
            log "no maxent summary for $env seed $seed: imitation_airl.py normalizes by itself"
          fi
          log "imitation AIRL ($GEN) $env --steps $STEPS --seed $seed ${norm_args[*]}"
          t0=$(date +%s)
          ok=true
          OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 TQDM_DISABLE=1 "$PY" bench/imitation_airl.py \
            --demos "$demos" --env "$env" --steps "$STEPS" --seed "$seed" \
            --eval-every "$EVAL_EVERY" --eval-episodes 10 --gen "$GEN" "${norm_args[@]}" \
            --out "$RESULTS" --log-dir "$name" 2> "$name.log" || {
            ok=false
            log "imitation failed for $env seed $seed (see $name.log); going on"
          }
          wall=$(( $(date +%s) - t0 ))
          echo "{\"system\": \"imitation-airl\", \"kind\": \"run\", \"gen\": \"$GEN\", \"env\": \"$env\", \"seed\": $seed, \"wall_s\": $wall, \"ok\": $ok}" \
            | tee -a "$RESULTS"
          ;;
        *)
          log "unknown system $sys (SYSTEMS holds maxent and/or imitation)"
          exit 2
          ;;
      esac
    done
  done
done

"$PY" - "$RESULTS" "$EVAL_EVERY" <<'PYEOF' | tee "$OUT/table.txt"
import json, statistics, sys
from collections import defaultdict

rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
every = int(sys.argv[2])
label = lambda r: f"{r['system']} ({r['gen']})" if r.get("gen") else r["system"]
curve = defaultdict(dict)      # (env, label, seed) -> {column step: normalized}
last = {}                      # (env, label, seed) -> (step, normalized) of the latest eval
final, wall = {}, {}
scales = defaultdict(set)      # env -> {(label, expert, random)}
for r in rows:
    key = (r["env"], label(r), r["seed"])
    if r["kind"] == "eval" and r.get("step") is not None:
        col = round(r["step"] / every) * every
        curve[key][col] = r.get("normalized")
        if key not in last or r["step"] >= last[key][0]:
            last[key] = (r["step"], r.get("normalized"))
        scales[r["env"]].add((label(r), r.get("expert_return"), r.get("random_return")))
    elif r["kind"] == "run":
        wall[key] = r.get("wall_s")
        if r.get("normalized_final") is not None:
            final[key] = r["normalized_final"]  # maxent: its summary's final evaluation
keys = sorted(set(curve) | set(wall))
fmt = lambda v: "-" if v is None else f"{v:.3f}"
col_name = lambda c: f"{c // 1000}k" if c % 1000 == 0 else str(c)
for env in sorted({k[0] for k in keys}):
    ks = [k for k in keys if k[0] == env]
    cols = sorted({c for k in ks for c in curve.get(k, {})})
    print(f"\n== {env}: normalized return (return - random) / (expert - random), "
          f"{every} env steps between evaluations")
    for lab, e, rnd in sorted(scales[env], key=str):
        print(f"   {lab}: expert {e}, random {rnd}")
    if len({(e, rnd) for _, e, rnd in scales[env]}) > 1:
        print("   NOTE: the systems' normalizations differ (a maxent summary was missing?)")
    head = f"{'system':<22} {'seed':>4} " + " ".join(f"{col_name(c):>6}" for c in cols) \
        + f" {'end':>6} {'wall_s':>7}"
    print(head)
    print("-" * len(head))
    for lab in sorted({k[1] for k in ks}):
        per_seed = [k for k in ks if k[1] == lab]
        ends, walls, at = [], [], defaultdict(list)
        for k in per_seed:
            c = curve.get(k, {})
            end = final.get(k, last.get(k, (None, None))[1])
            w = wall.get(k)
            print(f"{lab:<22} {k[2]:>4} " + " ".join(f"{fmt(c.get(s)):>6}" for s in cols)
                  + f" {fmt(end):>6} {'-' if w is None else f'{w:.0f}':>7}")
            for s in cols:
                if c.get(s) is not None:
                    at[s].append(c[s])
            if end is not None:
                ends.append(end)
            if w is not None:
                walls.append(w)
        mean = lambda xs: statistics.mean(xs) if xs else None
        if len(per_seed) > 1:
            print(f"{lab:<22} {'mean':>4} " + " ".join(f"{fmt(mean(at[s])):>6}" for s in cols)
                  + f" {fmt(mean(ends)):>6} {'-' if not walls else f'{mean(walls):.0f}':>7}")
PYEOF
