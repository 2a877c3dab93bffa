# Rig-simulator scenarios (`orbiter rig-sim --scenario NAME`). SYNTHETIC: these describe a
# simulated test rig, not measurements. SI units (K, Pa, s, m, rad); docs/rig.md explains every
# parameter. Keys under `defaults` apply to every scenario unless the scenario overrides them.
defaults:
  design: reference_compressor.yaml   # bundled design (config/)
  fluid: R410A                         # CoolProp name: R410A or R22 (also R32, R134a, R290, R407C)
  duration_s: 2.0
  seed: 1
  superheat_K: 11.0                    # suction superheat over the evaporating dew point
  compression:
    exponent: null                     # null: isentropic (CoolProp); a number: polytropic p V^n = const
    discharge_equalisation_deg: 25.0   # crank angle over which an opened chamber equalises with the plenum
    leak_speed_hz: 2.0                 # below ~this shaft speed leakage equalises the chambers
  backchamber:
    feed: port                         # port: intermediate-pressure port to a compression chamber; discharge: fed from discharge
    port_xy_m: [0.0, -0.0245]          # port position on the orbiter baseplate, orbiter frame
    tau_s: 0.08                        # first-order lag of the backchamber pressure
  motion:
    max_step_s: 2.0e-6                 # solver step for the "measured" motion (replay uses ~1 deg = 46 us)
  sensors:
    transducer_noise_pa: 3000.0        # white noise, 1 sigma
    transducer_offset_pa: 5000.0       # per-transducer zero offset, drawn in +-this
    transducer_drift_pa_s: 2000.0      # per-transducer linear drift rate, drawn in +-this
    plenum_noise_pa: 1500.0            # suction/discharge/backchamber gauges, 1 sigma
    probe_noise_m: 0.05e-6             # white noise, 1 sigma
    probe_quantum_m: 0.01e-6           # ADC resolution (readings are rounded to this)
    probe_gain_error: 0.01             # per-probe gain error, drawn in +-this (relative)
    runout_dish_m: 0.4e-6              # baseplate flatness: axisymmetric dish, depth at the baseplate rim
    runout_saddle_m: 0.25e-6           # baseplate flatness: saddle (cos 2 phi) amplitude at the rim
    runout_saddle_angle_rad: 0.6       # saddle orientation in the orbiter frame
    mounting_tilt_rad: [2.0e-6, -1.5e-6]   # probe-plane tilt about x and y (probes not square to the shaft)

scenarios:
  steady-high-load-a:
    description: "Steady, high pressure and high load at 60 Hz (as the paper's Fig. 7, condition A): evaporating 7.2 C, condensing 54.4 C"
    T_evap_K: 280.35
    T_cond_K: 327.55
    speed:
      kind: steady
      speed_hz: 60.0
  steady-high-load-b:
    description: "Steady, high pressure and high load at 60 Hz (as the paper's Fig. 7, condition B): evaporating 12.8 C, condensing 60.0 C"
    T_evap_K: 285.95
    T_cond_K: 333.15
    speed:
      kind: steady
      speed_hz: 60.0
  startup:
    description: "Start-up from rest: equalised pressures, speed ramp to 60 Hz, pressure ratio and backchamber pressure building up; the orbiter lifts off the crank case and seats against the fixed scroll"
    duration_s: 3.0
    T_evap_K: 280.35
    T_cond_K: 327.55
    T_equalised_K: 298.15              # saturation temperature of the equalised system at rest
    pressure_tau_s: 0.6                # time constant of the suction/discharge build-up after the start
    speed:
      kind: ramp
      speed_hz: 60.0
      t_rest_s: 0.1                    # at rest before the motor starts
      t_ramp_s: 0.35                   # 0 -> speed_hz (quintic smooth step)
