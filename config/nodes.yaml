# Parameters of the orbiter_ros node suite, for
#   <node> --ros-args --params-file config/nodes.yaml
# (orbiter suite passes this file to every node it starts). Units are SI; every parameter is
# declared with a descriptor (ros2 param describe shows the text and ranges).
pressure_ingest:
  ros__parameters:
    design_file: ""            # compressor design YAML; "" = bundled config/reference_compressor.yaml
    source: transducers        # transducers (/rig/pressures) | chambers (/rig/chamber_pressures)
    queue_depth: 5000          # reliable keep-last depth of every data topic (samples)
    block_samples: 20          # samples per message to dynamics on the hidden /orbiter/_ingest_block
    block_period_ms: 5         # a partly filled block goes out after at most this long (ms)
    new_stream_jump_s: 0.5     # stamps going back by >= this (s) start a new stream (a bag played again); less: stale, rejected

dynamics:
  ros__parameters:
    design_file: ""
    scheme: stabilised         # stabilised (default) | paper (position-level Newmark, comparison only)
    inputs: block              # block (crank + loads in blocks from pressure_ingest) | topics (/rig/crank, /orbiter/loads)
    queue_depth: 5000
    block_samples: 20          # samples per message to the monitor on the hidden /orbiter/_dynamics_block
    block_period_ms: 5
    new_stream_jump_s: 0.5     # stamps going back by >= this (s) start a new stream (a bag played again); less: stale, rejected

monitor:
  ros__parameters:
    design_file: ""
    use_probes: true           # pair samples with /rig/probes and publish the measured wobble
    rerun: ""                  # "" off | spawn | connect | connect:URL | path/to/file.rrd
    rerun_every_n: 1           # Rerun: every N-th sample of the per-sample signals (events, contact changes exact)
    rerun_pressures_topic: /rig/pressures   # with rerun: the rig pressures for the pressure view ("" none)
    event_threshold_N: 0.001   # a contact family is "in contact" above this resultant force (N)
    inputs: block              # block (from dynamics, and outputs to bag_replay in blocks) | topics (/orbiter/state, /orbiter/contact)
    queue_depth: 5000
    block_samples: 20          # samples per message to bag_replay on the hidden /orbiter/_record
    block_period_ms: 5
    new_stream_jump_s: 0.5     # stamps going back by >= this (s) start a new stream (a bag played again); less: stale, rejected

bag_replay:
  ros__parameters:
    bag: ""                    # rig bag to play (required)
    rate: 0.0                  # 1.0 real time, 2.0 twice as fast, 0.0 as fast as lossless lock-step allows
    window: 200                # samples in flight (flow control); must stay below queue_depth
    burst: 50                  # window full: wait until this many are done, then publish them back to back
    clock_rate_hz: 100.0       # /clock rate in sim time (like ros2 bag play --clock); 0 = every sample
    flow_control: true         # false: publish on schedule like a live rig (needs rate > 0)
    record: ""                 # results bag (MCAP) to write; "" = none
    record_source: block       # block (the monitor's /orbiter/_record) | topics (subscribe every output topic)
    end_of_stream_service: /monitor/end_of_stream   # called at the bag's end: the monitor closes open contact episodes ("" none)
    summary_file: ""
    wait_for_nodes_s: 120.0     # a numba compile after a cache miss: 30-70 s on a busy 2-core machine
    discovery_s: 3.5           # look for another replayer/rig/suite on the domain no sooner than this after start (s)
    link_wait_s: 10.0          # wait up to this long for every link of the suite to be matched at both ends (s)
    expect_nodes: ""           # the processing nodes whose statuses the look before sample 0 waits for (orbiter suite: its own)
    stall_timeout_s: 10.0
    late_ms: 50.0
    max_samples: 0
    progress_file: ""          # write the progress (total, published, done, lost, late) here every 0.5 s (JSON)
    stop_on_rejected: true     # a node rejected a sample (bad data): stop, record what is in flight, exit 2 with its message
