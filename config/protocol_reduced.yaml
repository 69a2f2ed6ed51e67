# A reduced protocol for tests and quick looks (format: docs/ros-interface.md, "Protocol
# files"): a few short trials per mode, ~1/8 of the paper protocol's simulation cost.
#   isometric at 0.91, 1.00, 1.08 l_m0 (0.6 s stimulation from 0.1 s, 0.9 s recorded);
#   concentric at 100, 400 and 1800 g from 0.97 l_m0 (0.5 s recorded);
#   quick release at 200 and 1000 g from l_m0, released 0.6 s after onset (force near
#   its plateau), 1.0 s recorded.
# 8 trials over 8 conditions, no rests, no repeats.
format: hill-rig-protocol/1
name: reduced
rest_s: 0.0
timing:
  isometric:     {stim_on_s: 0.1, stim_duration_s: 0.6, duration_s: 0.9}
  concentric:    {stim_on_s: 0.0, stim_duration_s: 1.0, duration_s: 0.5}
  quick_release: {stim_on_s: 0.0, stim_duration_s: 1.0, release_s: 0.6, duration_s: 1.0}
series:
  - {name: isometric, mode: isometric, lengths_rel: [0.91, 1.00, 1.08]}
  - {name: concentric, mode: concentric, length_rel: 0.97, loads_kg: [0.1, 0.4, 1.8]}
  - {name: quick_release, mode: quick_release, length_rel: 1.00, loads_kg: [0.2, 1.0]}
