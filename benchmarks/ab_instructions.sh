#!/usr/bin/env bash
# Instructions per lockstep tick of two commits, counted by valgrind's callgrind: the same
# count for the same code and inputs whatever else the machine is doing (a noisy machine
# cannot blur it, as it blurs wall time). Usage:
#   bash benchmarks/ab_instructions.sh A B [CASES]     (CASES: rest,moving,stack)
# Per case and commit: the instructions of a run of 3 s minus a run of 1 ms (start-up and
# imports cancel), divided by the extra ticks. PYTHONHASHSEED is fixed: dict layouts, and
# so the counts, would differ from run to run otherwise.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
a="$1"; b="$2"; cases="${3:-rest,moving,stack}"
# the interpreter as called, not its real path: a venv's python finds its packages by its own path
py="$(python -c 'import sys; print(sys.executable)')"
work="$(mktemp -d)"
trap 'git -C "$repo" worktree remove --force "$work/A" 2>/dev/null || true;
      git -C "$repo" worktree remove --force "$work/B" 2>/dev/null || true; rm -rf "$work"' EXIT
cat > "$work/case.py" <<'PY'
import sys
from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
cases = {
    "rest": ["plant.q0_rad=0.0"],
    "moving": ["reference.kind=sine", "reference.amplitude_rad=0.5", "reference.frequency_hz=0.2"],
    "stack": ["driver.kind=sim_can"],
}
run_config(load_config(None, [*cases[sys.argv[1]], f"loop.duration_s={sys.argv[2]}"]))
PY
count() {  # tree case duration -> instructions
  PYTHONHASHSEED=0 PYTHONPATH="$1" valgrind --tool=callgrind --callgrind-out-file=/dev/null \
    "$py" "$work/case.py" "$2" "$3" 2>&1 | sed -n 's/.*Collected : \([0-9]*\).*/\1/p'
}
declare -A tree
for label in A B; do
  rev="$a"; [ "$label" = B ] && rev="$b"
  git -C "$repo" worktree add --detach -q "$work/$label" "$rev"
  tree[$label]="$(bash "$repo/.ci/package_tree.sh" "$work/$label")"
done
echo "instructions per tick (callgrind; 3 s minus 1 ms of lockstep), A = $a, B = $b"
printf '%-8s %12s %12s %8s\n' case A B "B / A"
for c in ${cases//,/ }; do
  declare -A per
  for label in A B; do
    long=$(count "${tree[$label]}" "$c" 3)
    short=$(count "${tree[$label]}" "$c" 0.001)
    per[$label]=$(( (long - short) / 2999 ))
  done
  printf '%-8s %12d %12d %8.3f\n' "$c" "${per[A]}" "${per[B]}" \
    "$(python -c "print(${per[B]} / ${per[A]})")"
done
