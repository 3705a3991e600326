#!/usr/bin/env bash
# Runs the comparison of docs/training.md ("Results"): MAPPO, HAPPO and HC-MARL, 3 seeds each,
# on the settings below. Training runs (checkpoints, bundles) go to RUNS (default
# runs/compare); what a finished run leaves for the table and the curves is kept in ARCHIVE
# (default docs/results/runs, committed), so results survive the machine they ran on:
#   ARCHIVE/SETTING/RUN/summary.json   steps to complete and success, without and through the
#                                      filter (50 seeded episodes), wall time, env-steps
#   ARCHIVE/SETTING/RUN/config.toml    the run's config
#   ARCHIVE/SETTING/RUN/metrics.csv    its metrics, thinned to at most 250 updates (the curves)
# A run with a summary in ARCHIVE or an eval.json in RUNS is finished and skipped; an
# interrupted one resumes from its checkpoint, so calling the script again continues. Then it
# evaluates every finished run in RUNS not yet archived, archives it, draws
# ARCHIVE/../SETTING-learning_curves.svg and -agreement_curves.svg from every archived run with
# metrics, and writes ARCHIVE/../results.md and results.json.
#
#   scripts/experiments.sh [RUNS] [SETTING...]     SETTING: TASK:N:STEPS, e.g. rendezvous:3:2000000
#
# A task with a file in train/configs/ (predator-prey.toml) trains with it (--config).
# HCSWARM selects the binary (default: target/release/hcswarm, else cargo run --release);
# SEEDS and ALGOS narrow the runs (default "1 2 3" and "mappo happo hcmarl"); ARCHIVE moves the
# archive.
set -euo pipefail
shopt -s nullglob
runs=${1:-runs/compare}
shift || true
archive=${ARCHIVE:-docs/results/runs}
out=$(dirname "$archive")
settings=("$@")
if [ ${#settings[@]} -eq 0 ]; then
  settings=(rendezvous:3:2000000 rendezvous:5:6000000 navigation:3:20000000 predator-prey:3:20000000)
fi
if [ -n "${HCSWARM:-}" ]; then
  hcswarm=("$HCSWARM")
elif [ -x target/release/hcswarm ]; then
  hcswarm=(target/release/hcswarm)
else
  hcswarm=(cargo run --release --locked -q -p hcswarm --)
fi
mkdir -p "$runs" "$archive"
for setting in "${settings[@]}"; do
  IFS=: read -r task agents steps <<<"$setting"
  mkdir -p "$runs/$task-$agents"
  for seed in ${SEEDS:-1 2 3}; do
    for algo in ${ALGOS:-mappo happo hcmarl}; do
      run="$task-$agents/$algo-s$seed"
      dir="$runs/$run"
      [ -f "$archive/$run/summary.json" ] || [ -f "$dir/eval.json" ] && continue
      resume=()
      [ -f "$dir/checkpoint.mpk" ] && resume=(--resume)
      # A task's own settings, the same for every algorithm and seed (train/configs/).
      config=()
      [ -f "train/configs/$task.toml" ] && config=(--config "train/configs/$task.toml")
      echo "== $dir"
      "${hcswarm[@]}" train --algo "$algo" --task "$task" --agents "$agents" --seed "$seed" \
        --steps "$steps" --out "$dir" "${config[@]}" "${resume[@]}" > "$dir.log" 2>&1 || {
        echo "   failed, see $dir.log"; continue; }
      tail -n 2 "$dir.log"
    done
  done
done
# Evaluate every finished run the same way and archive what the table and curves need.
for eval in "$runs"/*/*/eval.json; do
  dir=$(dirname "$eval")
  run=${dir#"$runs"/}
  [ -f "$archive/$run/summary.json" ] && continue
  [ -f "$dir/eval50.json" ] || "${hcswarm[@]}" eval "$dir/bundle" --episodes 50 --seed 1 --safety \
    --json > "$dir/eval50.json"
  mkdir -p "$archive/$run"
  cp "$dir/config.toml" "$archive/$run/"
  python3 - "$dir" "$archive/$run" <<'PY'
import csv, json, sys
src, dst = sys.argv[1:]
rows = list(csv.DictReader(open(f"{src}/metrics.csv")))
step = max(1, -(-len(rows) // 250))
kept = rows[::step]
if kept[-1] is not rows[-1]:
    kept.append(rows[-1])
with open(f"{dst}/metrics.csv", "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
    w.writeheader()
    w.writerows(kept)
s = {"wall_s": float(rows[-1]["wall_s"]), "env_steps": int(float(rows[-1]["env_steps"]))}
for rep in json.load(open(f"{src}/eval50.json")):
    key = "_safe" if rep["safety"] else ""
    s["steps" + key] = rep["steps_mean"]
    s["success" + key] = rep["success_rate"]
json.dump(s, open(f"{dst}/summary.json", "w"), indent=1)
PY
done
# Curves per setting from every archived run with metrics: episode return (mean and spread over
# seeds per algorithm), HC-MARL's agreement rate.
for setting in "$archive"/*/; do
  name=$(basename "$setting")
  curves=("$setting"*/metrics.csv)
  [ ${#curves[@]} -eq 0 ] && continue
  "${hcswarm[@]}" plot "${curves[@]%/metrics.csv}" --out "$out/$name-learning_curves.svg" > /dev/null
  hcmarl=("$setting"hcmarl-*/metrics.csv)
  [ ${#hcmarl[@]} -gt 0 ] && "${hcswarm[@]}" plot "${hcmarl[@]%/metrics.csv}" --metric agreement \
    --out "$out/$name-agreement_curves.svg" > /dev/null
done
python3 - "$archive" "$out" <<'PY'
import glob, json, math, os, sys
archive, out = sys.argv[1:]
rows, uncurved = {}, []
for path in sorted(glob.glob(f"{archive}/*/*/summary.json")):
    setting, run = path.split("/")[-3:-1]
    algo = run.rsplit("-s", 1)[0]
    s = json.load(open(path))
    r = rows.setdefault((setting, algo), {k: [] for k in ["steps", "steps_safe", "success", "success_safe", "wall", "env_steps"]})
    for k in ["steps", "steps_safe", "success", "success_safe"]:
        r[k].append(s[k])
    r["wall"].append(s["wall_s"])
    r["env_steps"].append(s["env_steps"])
    if not os.path.exists(os.path.join(os.path.dirname(path), "metrics.csv")):
        uncurved.append((setting, run))
def ms(v):
    m = sum(v) / len(v)
    if len(v) == 1:
        return f"{m:.1f} (1 seed)"
    se = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1) / len(v))
    return f"{m:.1f} ± {se:.1f}"
pct = lambda v: f"{100 * sum(v) / len(v):.0f} %"
lines = ["| setting | algorithm | seeds | env-steps | steps to complete | through the filter | success | success through the filter | wall (min) |",
         "|---|---|---|---|---|---|---|---|---|"]
for (setting, algo), r in sorted(rows.items()):
    lines.append(f"| {setting} | {algo} | {len(r['steps'])} | {max(r['env_steps']):.3g} | {ms(r['steps'])} | {ms(r['steps_safe'])} | {pct(r['success'])} | {pct(r['success_safe'])} | {sum(r['wall']) / len(r['wall']) / 60:.1f} |")
# A setting's curves are redrawn once one of its archived runs has metrics; runs archived
# without them (their metrics were lost with the machine they ran on) are then missing there.
redrawn = {p.split("/")[-3] for p in glob.glob(f"{archive}/*/*/metrics.csv")}
missing = [f"{s}/{r}" for s, r in uncurved if s in redrawn]
if missing:
    lines += ["", "In the table but not in their setting's curves (metrics lost with the machine they ran on): " + ", ".join(missing) + "."]
open(f"{out}/results.md", "w").write("\n".join(lines) + "\n")
json.dump({f"{s}/{a}": r for (s, a), r in rows.items()}, open(f"{out}/results.json", "w"), indent=1)
print("\n".join(lines))
PY
