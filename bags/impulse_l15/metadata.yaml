rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    config: vertex.yaml
    config_sha256: 
      7a0e9c91e77903b4f3fa035a42414f83249d01fed86017f0710ef7a9f2608b1e
    corners: fr,fl,rr,rl
    description: 'SYNTHETIC data, not a rover log: chapter 4 obstacle impulse on one
      corner at a chassis height. Simulated by the vertex_suspension physics core
      with the sensor artifacts of the real logs; ground truth on /vertex/truth/*.'
    generator: vertex_suspension.sim.scenarios (vertex-suspension simulate)
    injected: '[]'
    load_cells: fr
    scenario: impulses
    scenario_params: '{"height_deg": 0.0, "impulse_corner": "fl", "impulse_duration_s":
      0.1, "impulse_t0_s": 2.0, "magnitude_Nm": 16000.0, "split": ""}'
    seed: '30'
    sensors: '{"actuator_lag_s": 0.05, "actuator_offset_m": -0.005211988833088872,
      "actuator_resolution_m": 2.54e-05, "dropouts": [[6.5, 0.3]], "encoder_bits":
      13, "glitch_period_s": 0.11, "rate_hz": 100.0}'
    synthetic: 'true'
    t0_ns: '1700000000000000000'
  duration:
    nanoseconds: 8000400000
  files:
  - duration:
      nanoseconds: 8000400000
    message_count: 4996
    path: impulse_l15.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000200000
  message_count: 4996
  relative_file_paths:
  - impulse_l15.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1700000000000200000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 771
    topic_metadata:
      name: /vertex/actuator/joint_states
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 771
    topic_metadata:
      name: /vertex/load_cell/fr
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/WrenchStamped
      type_description_hash: 
        RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77
  - message_count: 801
    topic_metadata:
      name: /vertex/imu
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 1051
    topic_metadata:
      name: /vertex/swingarm/joint_states
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 801
    topic_metadata:
      name: /vertex/truth/estimates
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 801
    topic_metadata:
      name: /vertex/truth/forces
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  version: 9
