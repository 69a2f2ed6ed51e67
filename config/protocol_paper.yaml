# The experimental protocol of Günther, Schmitt & Wank (2007), Sect. 2.1.2, as run by
# `experiment_client` against the rig node (format: docs/ros-interface.md, "Protocol files").
#
#   1. isometric series at 10 MTC lengths (2 s stimulation, 2 min rest);
#   2. concentric contractions, loads 100 ... 1800 g, twice each (1 s stimulation,
#      start length 0.97 l_m0 = the strain at 100 g, 2 min rest), then an isometric
#      check at l_m0 (fatigue, "at the end of each series");
#   3. quick-release contractions with the same loads, twice each (1.5 s stimulation:
#      1 s isometric pre-contraction, release at 1.0 s, 0.5 s after release), then the
#      isometric check at l_m0.
# 10 + 18 + 1 + 18 + 1 = 48 trials over 28 conditions (10 lengths + 9 + 9 loads; the
# checks repeat the isometric l_m0 condition). Timing of every trial is measured from its
# start (time_s = 0) and executed by the rig on its device clock. Rests are waited for on a
# real-time rig and skipped in sim time (realtime_factor = 0).
# Lengths are relative to l_m0 of the rig's parameter file (0.0615 m in config/table2.yaml).
format: hill-rig-protocol/1
name: guenther2007_sect2.1.2
rest_s: 120.0                  # s, rest after every trial (2 min)
timing:                        # s, per mode (the one definition: hill-rig simulate uses it too)
  isometric:     {stim_on_s: 0.1, stim_duration_s: 2.0, duration_s: 3.0}
  concentric:    {stim_on_s: 0.0, stim_duration_s: 1.0, duration_s: 1.2}
  quick_release: {stim_on_s: 0.0, stim_duration_s: 1.5, release_s: 1.0, duration_s: 1.6}
series:
  - name: isometric
    mode: isometric
    lengths_rel: [0.85, 0.88, 0.91, 0.94, 0.97, 1.00, 1.03, 1.06, 1.08, 1.10]
    repeats: 1
  - name: concentric
    mode: concentric
    length_rel: 0.97
    loads_kg: [0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0, 1.4, 1.8]
    repeats: 2                 # each load twice in a row
    check: {mode: isometric, length_rel: 1.00}
  - name: quick_release
    mode: quick_release
    length_rel: 1.00
    loads_kg: [0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0, 1.4, 1.8]
    repeats: 2
    check: {mode: isometric, length_rel: 1.00}
