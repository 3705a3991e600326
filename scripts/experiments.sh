#!/usr/bin/env bash
# Runs the comparison of docs/training.md ("Results"): MAPPO, HAPPO and HC-MARL, 3 seeds each,
# on the settings below, into RUNS (default runs/compare). Finished runs (eval.json present)
# are skipped, interrupted ones resume from their checkpoint, so calling it again continues.
# Then it evaluates every finished run's bundle (50 seeded episodes, without and through the
# safety filter), draws RUNS/SETTING/learning_curves.svg and agreement_curves.svg, and writes
# RUNS/results.md and RUNS/results.json.
#
#   scripts/experiments.sh [RUNS] [SETTING...]     SETTING: TASK:N:STEPS, e.g. rendezvous:3:2000000
#
# HCSWARM selects the binary (default: target/release/hcswarm, else cargo run --release);
# SEEDS and ALGOS narrow the runs (default "1 2 3" and "mappo happo hcmarl").
set -euo pipefail
shopt -s nullglob
runs=${1:-runs/compare}
shift || true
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
mkdir -p "$runs"
for setting in "${settings[@]}"; do
  IFS=: read -r task agents steps <<<"$setting"
  mkdir -p "$runs/$task-$agents"
  for seed in ${SEEDS:-1 2 3}; do
    for algo in ${ALGOS:-mappo happo hcmarl}; do
      dir="$runs/$task-$agents/$algo-s$seed"
      [ -f "$dir/eval.json" ] && continue
      resume=()
      [ -f "$dir/checkpoint.mpk" ] && resume=(--resume)
      echo "== $dir"
      "${hcswarm[@]}" train --algo "$algo" --task "$task" --agents "$agents" --seed "$seed" \
        --steps "$steps" --out "$dir" "${resume[@]}" > "$dir.log" 2>&1 || {
        echo "   failed, see $dir.log"; continue; }
      tail -n 2 "$dir.log"
    done
  done
done
# Evaluate every finished run the same way, then tabulate.
for eval in "$runs"/*/*/eval.json; do
  dir=$(dirname "$eval")
  [ -f "$dir/eval50.json" ] && continue
  "${hcswarm[@]}" eval "$dir/bundle" --episodes 50 --seed 1 --safety --json > "$dir/eval50.json"
done
# Curves per setting: episode return of every run (mean and spread over seeds per algorithm),
# HC-MARL's agreement rate.
for setting in "$runs"/*/; do
  finished=("$setting"*/eval.json)
  [ ${#finished[@]} -eq 0 ] && continue
  "${hcswarm[@]}" plot "${finished[@]%/eval.json}" --out "${setting}learning_curves.svg" > /dev/null
  hcmarl=("$setting"hcmarl-*/eval.json)
  [ ${#hcmarl[@]} -gt 0 ] && "${hcswarm[@]}" plot "${hcmarl[@]%/eval.json}" --metric agreement \
    --out "${setting}agreement_curves.svg" > /dev/null
done
python3 - "$runs" <<'PY'
import csv, glob, json, math, os, sys
runs = sys.argv[1]
rows = {}
for path in sorted(glob.glob(f"{runs}/*/*/eval50.json")):
    setting, run = path.split("/")[-3:-1]
    algo = run.rsplit("-s", 1)[0]
    reports = json.load(open(path))
    metrics = list(csv.DictReader(open(os.path.join(os.path.dirname(path), "metrics.csv"))))
    r = rows.setdefault((setting, algo), {"steps": [], "steps_safe": [], "success": [], "success_safe": [], "wall": [], "env_steps": []})
    for rep in reports:
        key = "_safe" if rep["safety"] else ""
        r["steps" + key].append(rep["steps_mean"])
        r["success" + key].append(rep["success_rate"])
    r["wall"].append(float(metrics[-1]["wall_s"]))
    r["env_steps"].append(int(float(metrics[-1]["env_steps"])))
def ms(v):
    if not v:
        return "-"
    m = sum(v) / len(v)
    if len(v) == 1:
        return f"{m:.1f} (1 seed)"
    se = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1) / len(v))
    return f"{m:.1f} ± {se:.1f}"
lines = ["| setting | algorithm | seeds | env-steps | steps to complete | through the filter | success | success through the filter | wall (min) |",
         "|---|---|---|---|---|---|---|---|---|"]
for (setting, algo), r in sorted(rows.items()):
    pct = lambda v: f"{100 * sum(v) / len(v):.0f} %" if v else "-"
    lines.append(f"| {setting} | {algo} | {len(r['steps'])} | {max(r['env_steps']):.3g} | {ms(r['steps'])} | {ms(r['steps_safe'])} | {pct(r['success'])} | {pct(r['success_safe'])} | {sum(r['wall']) / len(r['wall']) / 60:.1f} |")
open(f"{runs}/results.md", "w").write("\n".join(lines) + "\n")
json.dump({f"{s}/{a}": r for (s, a), r in rows.items()}, open(f"{runs}/results.json", "w"), indent=1)
print("\n".join(lines))
PY
