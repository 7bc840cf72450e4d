# Parameters of the inverse_dynamics node (doc/node.md describes each one).
#   ros2 run ledyn_ros inverse_dynamics --ros-args --params-file config/inverse_dynamics.yaml
inverse_dynamics:
  ros__parameters:
    model: puma560                  # a name from config/, a YAML/URDF path, or robot_description
    robot_description: ""           # URDF text when model is robot_description ("" = use the topic)
    joint_names: [joint_1, joint_2, joint_3, joint_4, joint_5, joint_6]   # model order
    state_source: joint_states      # joint_states | reference
    acceleration_cutoff_hz: 0.0     # low-pass on the differenced velocities, 0 = off
    acceleration_max_dt: 0.5        # s; a longer gap restarts the estimate
    joint_states_depth: 50          # reader history (best effort): ms of stall absorbed at 1 kHz
    payload_model: rigid_body       # rigid_body | paper (report eq. 18)
    command_terms: [inertial, coriolis, gravity]
    diagnostics_period: 1.0         # s
    warn_period: 5.0                # s between warnings of one reason
    executor: events                # events | single_threaded
    record: false
    bag_dir: bags
    rerun: ""                       # "" | spawn | connect | connect:<url> | save:<path.rrd>
