# The smallest useful protocol (unit tests of the machinery; format: docs/ros-interface.md,
# "Protocol files"): one isometric trial at l_m0 (0.6 s stimulation from 0.1 s, 0.8 s
# recorded) and two concentric ones at 100 and 1000 g from 0.97 l_m0 (0.4 s recorded).
format: hill-rig-protocol/1
name: tiny
rest_s: 0.0
timing:
  isometric:     {stim_on_s: 0.1, stim_duration_s: 0.6, duration_s: 0.8}
  concentric:    {stim_on_s: 0.0, stim_duration_s: 1.0, duration_s: 0.4}
series:
  - {name: isometric, mode: isometric, lengths_rel: [1.00]}
  - {name: concentric, mode: concentric, length_rel: 0.97, loads_kg: [0.1, 1.0]}
