# rt-ctrl default run: the firmware against the virtual rig, from q0 = 0.5 rad.
# Every key is optional; a missing key keeps the documented default (README.md).

model:                      # identified on the rig: thesis Table 4.1, J = 0.026
  inertia_kgm2: 0.026       # link + driveline inertia J [kg m^2/rad]
  positive:                 # friction for v > 0
    fs_nm: 0.5735           # static (breakaway) friction Fs [Nm]
    fc_nm: 0.3990           # Coulomb friction Fc [Nm]
    vs_rad_s: 0.0688        # Stribeck velocity vs [rad/s]
    beta: 1.0               # Stribeck shape [-]
    b_nms_rad: 0.0828       # viscous friction b [Nm s/rad]
  negative:                 # friction for v < 0
    fs_nm: 0.5123
    fc_nm: 0.3887
    vs_rad_s: 0.0817
    beta: 1.0
    b_nms_rad: 0.0790
  dynamic:                  # the dynamic laws (dahl, lugre, bliman_sorine): docs/friction_models.md
    sigma0_nm_rad: 1.0e4    # presliding stiffness [Nm/rad]: a torque T deflects by ~T/sigma0
    sigma1_nms_rad: 16.0    # lugre's bristle damping [Nm s/rad]
    alpha: 1.0              # dahl's shape exponent [-]
    bs_eps_rad: 2.0e-4      # bliman_sorine: the slow model's presliding distance [rad]
    bs_eta: 0.1             # bliman_sorine: the fast model's distance / bs_eps_rad [-]

plant:                      # the virtual arm and drive
  friction_set: mean        # mean (as the seed's analysis) | asymmetric (per direction)
  friction_scale: 1.0       # scale on the arm's dry friction (model error) [-]
  friction_law: stribeck    # stribeck | coulomb | coulomb_viscous | karnopp | dahl | lugre | bliman_sorine
  substeps: 8               # Moreau-Jean substeps per control period (first order)
  dynamic_substeps: 0       # implicit substeps for dahl, lugre, bliman_sorine; 0 = the law's own
  torque_lag_s: 0.0         # first-order drive torque lag [s]; 0 = none
  torque_limit_nm: 2.0      # drive torque limit [Nm]
  q0_rad: 0.5               # initial position [rad]
  v0_rad_s: 0.0             # initial velocity [rad/s]
  noise_counts: 0.0         # encoder noise std [counts]
  seed: 0                   # noise seed

encoder:
  counts_per_rev: 131072    # 17 bit single-turn
  wrap_bits: 32             # raw counter width; the firmware unwraps it

controller:                 # the firmware
  kp: 0.4                   # [Nm/rad]
  kd: 0.02                  # [Nm s/rad], on the velocity estimate
  L: 80.0                   # observer gain [1/s]; L_c = 73.07 for the mean set
  r: 1.0                    # compensation scale: 1 exact, <1 under, >1 over, 0 off
  friction_set: mean        # compensator's parameters: mean | asymmetric
  observer_hold: zoh        # discretisation of q in the observer: zoh | foh (docs/firmware.md)
  torque_limit_nm: 2.0      # command clamp [Nm]
  soft_limit_rad: 6.2832    # |q| beyond this latches a fault [rad]
  max_bad_samples: 3        # consecutive bad/missing samples tolerated
  max_speed_rad_s: 0.0      # plausibility: fastest the arm can move; 0 = derived (docs/firmware.md)
  jump_margin_counts: 16    # plausibility: counts allowed on top of the speed limit

reference:
  kind: hold                # hold | step | ramp | sine | p2p
  offset_rad: 0.0
  amplitude_rad: 0.0
  rate_rad_s: 0.0
  frequency_hz: 0.0
  start_s: 0.0
  move_s: 1.0               # p2p: duration of one move [s]
  dwell_s: 1.0              # p2p: dwell after each move [s]

loop:
  rate_hz: 1000.0
  duration_s: 20.0
  clock: lockstep           # lockstep (simulated time) | realtime (wall clock)
  spin_s: 0.0002
  late_threshold_s: 0.0001
  read_timeout_s: 0.0005
  enable_timeout_s: 1.0

driver:
  kind: sim                 # the virtual rig in this process

safety:                     # second opinions (docs/faults.md)
  cycle_counter_object: 0x2010   # the drive's SYNC counter object in TPDO1/TPDO2; 0 = none
  position_margin_counts: 256    # encoder against the drive's 0x6064 (position_source encoder)
  position_offset_counts: 0      # the expected encoder - 0x6064 offset at bring-up
  stuck_torque_margin_nm: 0.1    # a reading still under |u| > Fs + this is a stuck sensor
  stuck_s: 0.02                  # ... for this long
  still_max_s: 0.0               # any reading unchanged this long is stuck; 0 = off
  coast_travel_max_rad: 1.0      # the arm's travel until the drive's own torque off
