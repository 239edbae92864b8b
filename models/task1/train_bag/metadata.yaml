rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    bag_dynamics.format: '1'
    bag_dynamics.frame: 'rep103 (z up, right-handed, metres); source file frame: rep103'
    bag_dynamics.keypoint_spec: '{"mesh_vertices":664,"keypoint_indices":[97,91,86,306,301,297,517,511,507,618,621,625,108,112,118,317,322,327,527,532,538,642,645,649,102,312,522,123,333,543,580],"edges":[[97,91],[91,86],[306,301],[301,297],[517,511],[511,507],[97,306],[306,517],[91,301],[301,511],[86,297],[297,507],[618,621],[621,625],[618,517],[625,507],[108,112],[112,118],[317,322],[322,327],[527,532],[532,538],[108,317],[317,527],[112,322],[322,532],[118,327],[327,538],[642,645],[645,649],[642,527],[649,538],[102,312],[312,522],[102,97],[312,306],[522,517],[102,108],[312,317],[522,527],[123,333],[333,543],[123,86],[333,297],[543,507],[123,118],[333,327],[543,538],[580,91],[580,112],[580,102],[580,123]],"groups":{"front":[97,91,86,306,301,297,517,511,507,618,621,625],"back":[108,112,118,317,322,327,527,532,538,642,645,649],"left":[102,312,522],"right":[123,333,543],"bottom":[580]},"handle_keypoint_indices":[618,621,625,642,645,649],"description":"Keypoints
      of the generated tote bag (664 vertices, spacing 0.02 m)."}'
    bag_dynamics.source: generated
    bag_dynamics.source_file: s1_soft_ballin_f_f_ballmove_train.h5
    bag_dynamics.split: train
    bag_dynamics.task: s1_soft_ballin_f_f_ballmove
  duration:
    nanoseconds: 907700000000
  files:
  - duration:
      nanoseconds: 907700000000
    message_count: 23553
    path: s1_soft_ballin_f_f_ballmove_train.mcap
    starting_time:
      nanoseconds_since_epoch: 1000000000
  message_count: 23553
  relative_file_paths:
  - s1_soft_ballin_f_f_ballmove_train.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 7808
    topic_metadata:
      name: /bag_dynamics/keypoints
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/PointCloud2
      type_description_hash: 
        RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5
  - message_count: 7808
    topic_metadata:
      name: /bag_dynamics/spheres
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/PointCloud2
      type_description_hash: 
        RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5
  - message_count: 7808
    topic_metadata:
      name: /bag_dynamics/action
      offered_qos_profiles: []
      serialization_format: cdr
      type: bag_dynamics_msgs/msg/Action
      type_description_hash: 
        RIHS01_64d9867a38d716a6b7b90841e0a090a4425d06b88c96939308ca0328227ad0d6
  - message_count: 128
    topic_metadata:
      name: /bag_dynamics/episode
      offered_qos_profiles: []
      serialization_format: cdr
      type: bag_dynamics_msgs/msg/Episode
      type_description_hash: 
        RIHS01_ba100e8efa3d1a6f0891dd9d1bb5b8ed714ab76c6531e54ae317299388b1f9ef
  - message_count: 1
    topic_metadata:
      name: /tf_static
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: tf2_msgs/msg/TFMessage
      type_description_hash: 
        RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087
  version: 9
