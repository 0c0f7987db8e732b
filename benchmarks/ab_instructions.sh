#!/usr/bin/env bash
# Instructions per lockstep tick of two commits, counted by valgrind's callgrind: the same
# count for the same code and inputs whatever else the machine is doing (a noisy machine
# cannot blur it, as it blurs wall time). Usage:
#   bash benchmarks/ab_instructions.sh A B [CASES]     (CASES: rest,moving,stack)
#   NATIVE=1 bash benchmarks/ab_instructions.sh A B [CASES]
# Per case and commit: the instructions of a run of 4 s minus a run of 2 s, divided by the
# 2000 ticks between: what happens once (imports, the bring-up, numba's first call, the
# record's last chunk) is in both runs and cancels. PYTHONHASHSEED is fixed: dict layouts,
# and so the counts, would differ from run to run otherwise.
# NATIVE=1 builds each commit's compiled tick (rt-ctrl native build, into a temporary
# cache) and counts only inside the compiled loop (callgrind --toggle-collect of
# loop.run); without it both run pure and the whole process is counted.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
a="$1"; b="$2"; cases="${3:-rest,moving,stack}"
native="${NATIVE:-0}"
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
count() {  # label case duration -> instructions
  local toggle=()
  [ "$native" = 1 ] && toggle=(--toggle-collect=CPyDef_loop___run)
  PYTHONHASHSEED=0 PYTHONPATH="${tree[$1]}" RT_CTRL_NATIVE="$native" \
    RT_CTRL_NATIVE_DIR="$work/cache-$1" valgrind --tool=callgrind \
    --callgrind-out-file=/dev/null "${toggle[@]}" "$py" "$work/case.py" "$2" "$3" 2>&1 |
    sed -n 's/.*Collected : \([0-9]*\).*/\1/p'
}
declare -A tree
for label in A B; do
  rev="$a"; [ "$label" = B ] && rev="$b"
  git -C "$repo" worktree add --detach -q "$work/$label" "$rev"
  tree[$label]="$(bash "$repo/.ci/package_tree.sh" "$work/$label")"
  if [ "$native" = 1 ]; then
    # from $work: `python -m` puts the current directory first, and the repository's
    # own rt_ctrl/ would be built instead of the tree's
    (cd "$work" && PYTHONPATH="${tree[$label]}" RT_CTRL_NATIVE_DIR="$work/cache-$label" \
      "$py" -m rt_ctrl native build > /dev/null)
  fi
done
what="pure"; [ "$native" = 1 ] && what="compiled, inside loop.run"
echo "instructions per tick (callgrind; 4 s minus 2 s of lockstep, $what), A = $a, B = $b"
printf '%-8s %12s %12s %8s\n' case A B "B / A"
for c in ${cases//,/ }; do
  declare -A per
  for label in A B; do
    long=$(count "$label" "$c" 4)
    short=$(count "$label" "$c" 2)
    per[$label]=$(( (long - short) / 2000 ))
    if [ "${per[$label]}" -le 0 ]; then
      echo "ab_instructions: no count for $label ($c): did its run go compiled?" >&2
      exit 1
    fi
  done
  printf '%-8s %12d %12d %8.3f\n' "$c" "${per[A]}" "${per[B]}" \
    "$(python -c "print(${per[B]} / ${per[A]})")"
done
