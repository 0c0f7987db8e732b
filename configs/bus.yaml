# The shared virtual CAN bus: the firmware against `sim-plant serve` over a Unix socket that
# other python-can programs join at the same time (docs/lab.md, "The shared virtual bus").
#   Start the rig first (it hosts the bus in the per-user runtime directory):
#       sim-plant serve --config bus --mode wall
#   then:  rt-ctrl run --config bus
#   and beside it, with the same interface and channel as below:
#       python -m can.viewer -i rtbus -c bus
#       python -m can.logger -i rtbus -c bus -f bus.log
# Everything but the transport lines is configs/hil.yaml's.

controller:
  max_bad_samples: 10       # a missing TPDO is held over; 10 in a row (10 ms) faults.

loop:
  rate_hz: 1000.0
  duration_s: 5.0
  clock: realtime           # the drive is in another process: pace by the wall clock
  read_timeout_s: 0.0008    # SYNC -> TPDO deadline within the 1 ms period [s]
  preflight_s: 0.5          # measure the wake-up latency first; refuse in one line if short
  overrun: fault            # a stall of more than 10 periods, or 50 skipped in one second,
  max_missed_ticks: 10      # stops the run (OVERRUN); fewer are counted, and the run exits 4
  max_missed_per_s: 50

driver:
  kind: cia402              # CiA 402 drive, cyclic synchronous torque, over python-can
  node_id: 1
  position_source: drive    # 0x6064 in the TPDO
  lost_comm_action: fault   # 0x6007
  rpdo_deadline_ms: 20      # drive faults if RPDOs stop this long (0x1400 sub 5)
  consumer_heartbeat_ms: 50 # ... or the controller heartbeat (0x1016)
  can:
    interface: rtbus                  # transport: the shared bus (python -m can.* -i rtbus)
    channel: bus                      # transport: <runtime dir>/bus (-c bus)
    bitrate: 1000000
  encoder:
    port: encoder                     # transport: the rig's encoder pty (<runtime dir>/encoder)
    baudrate: 2500000
