# The HIL rig: the firmware against `sim-plant serve` (virtual CiA 402 drive over SLCAN, virtual encoder).
#   configs/hil.yaml: against `sim-plant serve`. Start the rig first:
#       sim-plant serve --config configs/hil.yaml --mode wall
#     then: rt-ctrl run --config configs/hil.yaml
#     (--mode wall: the arm moves for the time that really passes, also over a tick the
#     controller skipped; --mode sync with --set loop.clock=lockstep is deterministic.)
#   configs/rig.yaml: against the lab's devices (the USB-serial adapter's latency timer
#     must be 1 ms, docs/protocol.md). The two files differ only in the transport lines.
# Position: by default from the drive (0x6064 in TPDO1, position_source: drive), which is
#   what a lab drive with its own encoder input gives. position_source: encoder reads the
#   serial encoder instead, and its protocol is rt-ctrl's own (a T-format-style request/
#   reply with CRC-8, docs/protocol_encoder.md), not a maker's: check that your encoder
#   speaks it (or write a client with the same interface) before you use it.

controller:
  max_bad_samples: 10       # a missing TPDO is held over; 10 in a row (10 ms) faults.
                            # The drive faults by itself after rpdo_deadline_ms (20 ms).
                            # 3 (the default) tripped on 4 ms scheduler stalls here.

loop:
  rate_hz: 1000.0
  duration_s: 5.0
  clock: realtime           # the drive is in another process: pace by the wall clock
  read_timeout_s: 0.0008    # SYNC -> TPDO deadline within the 1 ms period [s]
  preflight_s: 0.5          # the desk profile: measure the wake-up latency first and refuse
                            # in one line if this PC cannot hold 1 kHz (it names the fix:
                            # --rt-priority 80 --cpus 1, or a slower loop.rate_hz)
  overrun: fault            # a stall of more than 10 periods (half the drive's 20 ms RPDO
  max_missed_ticks: 10      # deadline), or 50 skipped in one second, stops the run (OVERRUN);
  max_missed_per_s: 50      # fewer are counted, and the run exits 4 (lost ticks)

driver:
  kind: cia402              # CiA 402 drive, cyclic synchronous torque, over python-can
  node_id: 1
  position_source: drive    # 0x6064 in the TPDO (or: encoder, the serial line)
  lost_comm_action: fault   # 0x6007
  rpdo_deadline_ms: 20      # drive faults if RPDOs stop this long (0x1400 sub 5)
  consumer_heartbeat_ms: 50 # ... or the controller heartbeat (0x1016)
  can:
    interface: rtslcan                # transport: sim-plant serve's SLCAN pty
    channel: can                      # transport: the rig's pty, <runtime dir>/can
    bitrate: 1000000
  encoder:
    port: encoder                     # transport: <runtime dir>/encoder
    baudrate: 2500000
