#!/usr/bin/env bash
# The test suite on a loaded PC: RUNS runs of `python -m pytest` (the whole suite, the
# wall-clock tests included) in a row, beside BURNERS CPU burners (a busy loop each, at
# normal priority), and a line per run: its result, its wall time and the load average.
# Ends with "N of N runs passed" and the median run time; exit 1 if any run failed.
#
#   bash benchmarks/stress_tests.sh [RUNS (20)] [BURNERS (2)] [-- PYTEST ARGS]
#
# Run it from the repository root in the venv the tests use. What else the machine runs
# meanwhile (other users, a desktop) adds to the load: the load column says how much.
#
# STRESS_LEDGER=FILE appends each run's line to FILE with the commit it ran at, so that
# a series can go on in another session at the same commit; at the end the script says
# how many runs in a row have passed at this commit in FILE, counted back from its last
# line. A failure, or a run at another commit, ends the count; a run on a changed tree
# ("COMMIT+dirty") or with PYTEST ARGS ("COMMIT+args") counts for no commit.
# The project keeps its ledger in the repository, benchmarks/stress_ledger.txt, so that
# a series outlives the machine it ran on; "the commit" is therefore the last commit that
# changed anything but that file (committing the ledger does not end its own series).
set -uo pipefail
runs="${1:-20}"
burners="${2:-2}"
shift $(( $# > 2 ? 2 : $# ))
[ "${1:-}" = "--" ] && shift
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done; }
trap cleanup EXIT
trap 'cleanup; exit 130' INT TERM
for _ in $(seq "$burners"); do
    python3 -c 'while True: pass' &
    pids+=($!)
done
log="$(mktemp -d)"
ledger="${STRESS_LEDGER:-}"
own=":(exclude)benchmarks/stress_ledger.txt"
commit="$(git log -1 --format=%H -- . "$own" 2>/dev/null | cut -c1-12)"
[ -n "$commit" ] || commit=unknown
[ -n "$(git status --porcelain -- . "$own" 2>/dev/null)" ] && commit="$commit+dirty"
[ $# -gt 0 ] && commit="$commit+args"  # a part of the suite is not the suite
echo "stress: $runs runs of python -m pytest $* beside $burners CPU burners on $(nproc) CPUs"
passed=0
times=()
for i in $(seq "$runs"); do
    t0=$(date +%s.%N)
    python -m pytest -p no:cacheprovider "$@" > "$log/run$i.txt" 2>&1
    status=$?
    t1=$(date +%s.%N)
    dt=$(python3 -c "print(f'{$t1 - $t0:.0f}')")
    times+=("$dt")
    tail="$(grep -E '[0-9]+ (passed|failed)' "$log/run$i.txt" | tail -1)"
    if [ "$status" = 0 ]; then passed=$((passed + 1)); verdict=pass; else verdict="FAIL ($status)"; fi
    line="$(printf 'run %2d  %-9s %5s s  load %s  %s' "$i" "$verdict" "$dt" \
        "$(cut -d' ' -f1-3 /proc/loadavg)" "$tail")"
    echo "$line"
    [ -n "$ledger" ] && echo "$(date -u +%FT%TZ) $commit $line" >> "$ledger"
    if [ "$status" != 0 ]; then
        grep -E '^(FAILED|ERROR) ' "$log/run$i.txt" | head -5 | sed 's/^/        /'
    fi
done
median=$(printf '%s\n' "${times[@]}" | sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}')
echo "stress: $passed of $runs runs passed; median run $median s; logs in $log"
if [ -n "$ledger" ]; then
    streak=$(tac "$ledger" | awk -v c="$commit" '$2 != c || $5 != "pass" {exit} {n++} END {print n+0}')
    case "$commit" in
        *+dirty|*+args) echo "ledger $ledger: a changed tree or pytest arguments; such runs count for no commit" ;;
        *) echo "ledger $ledger: $streak runs in a row passed at $commit" ;;
    esac
fi
[ "$passed" = "$runs" ]
