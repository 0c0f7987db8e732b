#!/usr/bin/env bash
# The wheel as a user gets it: built, installed into a fresh venv, run from a directory
# that holds folders named tools/, drivers/ and sim_plant/ (they must not shadow anything).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'kill "${rig_pid:-}" 2>/dev/null || true; rm -rf "$work"' EXIT

python -m pip wheel --no-deps -q -w "$work/dist" "$repo"
python -m venv "$work/venv"
"$work/venv/bin/pip" install -q "$work"/dist/rt_ctrl-*.whl
cd "$work"
mkdir -p tools drivers sim_plant
touch tools/__init__.py drivers/__init__.py sim_plant/__init__.py
bin="$work/venv/bin"

top="$("$bin/python" - <<'PY'
import importlib.metadata as md
print(" ".join(sorted(md.distribution("rt-ctrl").read_text("top_level.txt").split())))
PY
)"
[ "$top" = "rt_ctrl" ] || { echo "wheel installs top-level packages: $top"; exit 1; }

"$bin/rt-ctrl" --version
# the compiled tick's sources are in the wheel: rt-ctrl native build compiles the C module too
"$bin/python" -c "from rt_ctrl import native; print(native.source_key(), \
*(native.c_source_path(n).name for n in native.NATIVE_C_MODULES))"
"$bin/rt-ctrl" run --duration 2
"$bin/python" -m rt_ctrl run --duration 0.5 --json > /dev/null
"$bin/python" -c "import can; can.Bus(interface='virtual', channel='x').shutdown()"
"$bin/python" -c "from rt_ctrl.drivers.slcan_bus import RtSlcanBus; import can; \
assert can.interfaces.BACKENDS['rtslcan'] == ('rt_ctrl.drivers.slcan_bus', 'RtSlcanBus')"

# the packaged configurations by name, and the lab's files from the wheel
"$bin/rt-ctrl" config show --config bus > /dev/null
"$bin/rt-ctrl" lab-files --out "$work/lab" > /dev/null
[ -x "$work/lab/tools/can-up.sh" ] && [ -s "$work/lab/tools/rt-ctrl.service" ] \
    && [ -s "$work/lab/docs/lab.md" ] || { echo "lab-files: incomplete"; exit 1; }

# the virtual rig across processes, with the packaged hil configuration
"$bin/rt-ctrl" config show hil > hil.yaml
"$bin/sim-plant" serve --config hil.yaml --mode wall --link-dir "$work/dev" \
    --paths-file "$work/paths.json" --duration 30 2> rig.err > rig.out &
rig_pid=$!
for _ in $(seq 100); do [ -s "$work/paths.json" ] && break; sleep 0.1; done
[ -s "$work/paths.json" ] || { cat rig.err; exit 1; }
status=0
"$bin/rt-ctrl" run --config hil.yaml --duration 2 --record "$work/hil.mcap" \
    --set "driver.can.channel=$work/dev/can" --set "driver.encoder.port=$work/dev/encoder" \
    --set loop.overrun=skip --set controller.max_bad_samples=100 --set loop.preflight_s=0 \
    --set driver.rpdo_deadline_ms=200 --set driver.consumer_heartbeat_ms=400 \
    --set safety.coast_travel_max_rad=10 \
    || status=$?  # a smoke test on a shared machine: count its stalls, do not fault on them
# 4: completed, but the wall-clock run lost a tick or a sample on this shared machine
[ "$status" = 0 ] || [ "$status" = 4 ] || { echo "HIL run exited $status"; exit 1; }
"$bin/rt-ctrl" replay "$work/hil.mcap"
kill "$rig_pid"

# the desk profile by name: the rig stepped by SYNC (its default mode), the loop paced; a
# late tick runs late, so none is skipped whatever the machine does (a rig stalled past
# the 0.1 s read timeout would lose a sample, and say so: exit 4)
"$bin/sim-plant" serve --config desk --link-dir "$work/desk" \
    --paths-file "$work/desk.json" --duration 60 2> desk-rig.err > desk-rig.out &
rig_pid=$!
for _ in $(seq 100); do [ -s "$work/desk.json" ] && break; sleep 0.1; done
[ -s "$work/desk.json" ] || { cat desk-rig.err; exit 1; }
status=0
"$bin/rt-ctrl" run --config desk --duration 2 --json --set "driver.can.channel=$work/desk/bus" \
    > desk-run.json || status=$?
kill "$rig_pid"
"$bin/python" - "$status" desk-run.json <<'PY'
import json, sys
status, s = int(sys.argv[1]), json.load(open(sys.argv[2]))
ok = s["paced"] and s["skipped_periods"] == 0 and s["ticks"] == 2000 and not s["fault"]
assert ok and (status == 0 or (status == 4 and s["bad_samples"] > 0)), (status, s)
PY
echo "wheel check: ok"
