# Parameters of the rig node (node /rig) with their defaults, as a ROS 2 params file:
#     rig_node --ros-args --params-file config/rig_node.yaml -p mode:=isometric
# The full list with units, ranges and meaning: msg_defs/interfaces.yaml (nodes.rig.parameters)
# and docs/ros-interface.md. Instrument settings default to the model parameter file
# (config/table2.yaml, section instruments) and are left out here on purpose.
/rig:
  ros__parameters:
    mode: concentric              # isometric | concentric | quick_release
    load_kg: 0.1                  # kg, hanging mass (> 0)
    length_m: 0.0                 # m, MTC (start) length; 0 = the mode's default
    variant: none                 # none | parallel_damping | serial_damping_constant |
                                  # serial_damping_force_dependent | external_damping
    params_file: ""               # "" = config/table2.yaml
    seed: 0                       # transducer noise seed (trial i: seed * 1000000 + i)
    realtime_factor: 1.0          # 1 = wall clock, 0 = as fast as possible (+ /clock)
    rt_priority: 0                # SCHED_FIFO priority of the device loop (0 = normal)
    batch_size: 50                # samples per ~/samples message
    publish_states: false         # true model states in ~/samples (debugging only)
    pause_between_trials: true    # realtime_factor 0: clock stands still between trials
    stim_out_of_range: reject     # reject | clamp (NaN / inf are always rejected)
    plan:                         # the timed trial plan run by ~/start_trial, s
      stim_on_s: 0.0
      stim_duration_s: 1.0
      stim_level: 1.0
      release_s: -1.0             # < 0: no timed release
      duration_s: 1.2
