# The desk profile: the firmware against `sim-plant serve` on an ordinary, busy PC, at normal
# priority, across processes over the shared virtual CAN bus (docs/lab.md, "The desk profile").
#   Start the rig first (sync mode, its default: the arm advances one period per SYNC):
#       sim-plant serve --config desk
#   then:  rt-ctrl run --config desk --duration 60
#   and beside it, with the same interface and channel as below:
#       python -m can.viewer -i rtbus -c bus
#
# The loop is paced: simulated time, each tick on its wall-clock deadline, but a tick the
# scheduler kept waiting runs late instead of being skipped, and the ticks after it catch up.
# The arm only moves on SYNC, so a stall of this PC delays the run and changes nothing in it:
# the counts are those of a lockstep run, tick for tick. What it does not show is how the
# firmware copes with real lateness; that is configs/bus.yaml and configs/hil.yaml (the
# realtime clock, which need the CPU every millisecond) and configs/rig.yaml in the lab.
# Bring-up refuses a drive that does not say its arm is stepped by SYNC (0x2011): a rig in
# --mode wall, or a real drive.

controller:
  max_bad_samples: 10       # a TPDO missing after read_timeout_s is held over; 10 in a row fault

loop:
  rate_hz: 1000.0
  duration_s: 5.0
  clock: paced              # simulated time paced by the wall clock; a late tick runs late
  spin_s: 0.0               # no busy-wait before a deadline: a paced tick loses nothing by
                            # waking a little late, and the CPU is better left to the rig
  late_threshold_s: 0.001   # a tick 1 ms or more behind its deadline counts late
  read_timeout_s: 0.1       # SYNC -> TPDO [s]: a desk PC keeps a process waiting for tens of
                            # milliseconds now and then; in simulated time a late answer only
                            # delays the tick (a dead rig still faults: 10 x 0.1 s)

driver:
  kind: cia402              # CiA 402 drive, cyclic synchronous torque, over python-can
  node_id: 1
  position_source: drive    # 0x6064 in the TPDO
  lost_comm_action: fault   # 0x6007
  rpdo_deadline_ms: 250     # drive faults if RPDOs stop this long (0x1400 sub 5): beyond a desk
                            # PC's stalls; the arm does not move without SYNCs meanwhile
  consumer_heartbeat_ms: 500  # ... or the controller heartbeat (0x1016)
  can:
    interface: rtbus                  # transport: the shared bus (python -m can.* -i rtbus)
    channel: bus                      # transport: <runtime dir>/bus (-c bus)
    bitrate: 1000000
