rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    design: reference-residential-scroll
    generator: orbiter_ros rig-sim
    generator_version: 0.1.0
    sample_rate_hz: '1080'
    scenario: startup
    seed: '1'
    synthetic: 'true'
  duration:
    nanoseconds: 3000000000
  files:
  - duration:
      nanoseconds: 3000000000
    message_count: 9723
    path: startup.mcap
    starting_time:
      nanoseconds_since_epoch: 1704067200000000000
  message_count: 9723
  relative_file_paths:
  - startup.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1704067200000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 3241
    topic_metadata:
      name: /rig/crank
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3241
    topic_metadata:
      name: /rig/pressures
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3241
    topic_metadata:
      name: /rig/probes
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  version: 9
