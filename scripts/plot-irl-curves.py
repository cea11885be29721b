# The README's HalfCheetah IRL figure from runs/irl-mujoco/results.jsonl (scripts/irl-mujoco.sh, TAG=gp10):
#   python3 scripts/plot-irl-curves.py docs/img/irl_halfcheetah_curve.png   (needs matplotlib)
import json, sys
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
rows = [json.loads(l) for l in open("runs/irl-mujoco/results.jsonl")]
fig, ax = plt.subplots(figsize=(9, 5.2), dpi=110)
for r in rows:
    if r.get("irl") == "HalfCheetah-v5" and r.get("tag") == "gp10":
        xs = [c["step"] / 1000 for c in r["curve"]]
        ys = [c["normalized"] for c in r["curve"]]
        ax.plot(xs, ys, marker="o", label=f"seed {r['seed']} (final {r['normalized_return']:.3f})")
ax.axhline(1.0, color="k", lw=1, ls="--", label="expert (demos, 6490)")
ax.axhline(0.9, color="grey", lw=0.8, ls=":", label="bar: 0.9")
ax.set_xlabel("env steps (thousands)")
ax.set_ylabel("normalized return (true reward, 10 deterministic episodes)")
ax.set_title("maxent up --irl on gym:HalfCheetah-v5 (preset [irl]: logit f(s,a), gradient penalty 10)")
ax.set_ylim(0, 1.15)
ax.grid(alpha=0.3)
ax.legend(loc="lower right")
fig.tight_layout()
fig.savefig(sys.argv[1])
