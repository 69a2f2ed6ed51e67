# hill_rig_ros ROS 2 interface contract (machine-readable).
#
# Every topic, service and parameter of the rig node, the experiment client and the
# analysis node: ROS type, the fields used, units, rate and QoS. The nodes create their
# endpoints from this file (read by hill_rig_ros/contract.py, ROS-free; the rclpy side in
# hill_rig_ros/nodes/endpoints.py), and the tests check the
# running graph against it. Only standard ROS 2 message types are used, so nothing has to
# be generated and the package installs from PyPI wheels. Human-readable version and the
# design reasons: docs/ros-interface.md.
#
# Units are SI. "device" rate = per 1 ms tick of the rig's device clock (1 kHz in sim time;
# in wall time 1 kHz x realtime_factor, as fast as possible when realtime_factor = 0).
format: hill-rig-interfaces/1

# QoS profiles referenced below. Nodes take overrides for any of them (constructor
# argument `qos`); these are the defaults.
qos_profiles:
  sensor_data:      # = rclpy qos_profile_sensor_data; 1 kHz live streams, loss tolerated
    reliability: best_effort
    durability: volatile
    history: keep_last
    depth: 5
  batch:            # lossless sample record: reliable, deep queue (4 s of samples at batch 50)
    reliability: reliable
    durability: volatile
    history: keep_last
    depth: 2000
  latched:          # state that a late joiner must see: reliable + transient local, depth 1
    reliability: reliable
    durability: transient_local
    history: keep_last
    depth: 1
  command:          # commands must not be lost
    reliability: reliable
    durability: volatile
    history: keep_last
    depth: 10
  clock:            # /clock: reliable writer matches rclpy's best-effort TimeSource reader too
    reliability: reliable
    durability: volatile
    history: keep_last
    depth: 1
  diagnostics:
    reliability: reliable
    durability: volatile
    history: keep_last
    depth: 10

# Column layout of rig/samples (std_msgs/Float64MultiArray). layout.dim[0]: label "sample",
# size = samples in this message; layout.dim[1]: label = the comma-joined column names
# below (the message describes itself), size = number of columns; data is row-major.
# Integers (k, counts, ADC codes, enum codes) are exact in float64.
sample_columns:
  - {name: k_device,       unit: "1",   desc: "device tick index since node start; stamp = epoch + k_device * 1 ms"}
  - {name: trial,          unit: "1",   desc: "trial id (1, 2, ... per start_trial)"}
  - {name: k,              unit: "1",   desc: "sample index within the trial, 0 .. N-1"}
  - {name: time_s,         unit: "s",   desc: "trial time = k * 1 ms"}
  - {name: stim,           unit: "1",   desc: "STIM applied from time_s to time_s + 1 ms, 0..1"}
  - {name: encoder_counts, unit: "1",   desc: "integer encoder counts, 0 at trial start, + when the load rises; 0 in isometric mode"}
  - {name: force_N,        unit: "N",   desc: "transducer reading (isometric mode); NaN where the mode has no transducer in line"}
  - {name: force_raw,      unit: "1",   desc: "transducer ADC code (isometric mode); NaN otherwise"}
  - {name: phase,          unit: "1",   desc: "phase code: 0 clamped, 1 held, 2 resting, 3 free"}
  - {name: lifted_off,     unit: "1",   desc: "1 once the load has lifted off in this trial, else 0"}
# Appended only when the rig parameter publish_states is true (true model states, for
# debugging and tests; the model lab must never use them).
state_columns:
  - {name: q,             unit: "1"}
  - {name: l_ce_m,        unit: "m"}
  - {name: l_m_m,         unit: "m"}
  - {name: v_m_m_per_s,   unit: "m/s"}
  - {name: f_mtc_N,       unit: "N"}
  - {name: height_m,      unit: "m"}
phase_codes: {clamped: 0, held: 1, resting: 2, free: 3}

nodes:
  rig:
    executable: rig_node
    publishers:
      force:
        topic: ~/force
        type: geometry_msgs/msg/WrenchStamped
        qos: sensor_data
        rate: device (isometric mode only; the other set-ups have no transducer in line)
        fields:
          header.stamp: {unit: s, desc: "device clock of the sample (exactly 1 ms apart)"}
          header.frame_id: {value: force_transducer}
          wrench.force.x: {unit: N, desc: "MTC tension as the transducer reads it (noise, ADC step); saturates at +/- transducer_range_N"}
      force_raw:
        topic: ~/force_raw
        type: std_msgs/msg/Int32
        qos: sensor_data
        rate: device (isometric mode only), published right after ~/force of the same tick
        fields:
          data: {unit: "1", desc: "ADC code; force_N = code * transducer_resolution_N"}
      encoder:
        topic: ~/encoder
        type: sensor_msgs/msg/JointState
        qos: sensor_data
        rate: device
        fields:
          header.stamp: {unit: s, desc: "device clock of the sample"}
          header.frame_id: {value: reel}
          name: {value: [load]}
          position: {unit: m, desc: "[load displacement] = counts * 5 um, + when the load rises, 0 at trial start; 0 in isometric mode"}
      encoder_counts:
        topic: ~/encoder_counts
        type: std_msgs/msg/Int32
        qos: sensor_data
        rate: device, published right after ~/encoder of the same tick
        fields:
          data: {unit: "1", desc: "integer encoder counts (20000 per revolution of the 100 mm reel)"}
      stimulation_applied:
        topic: ~/stimulation_applied
        type: std_msgs/msg/Float64
        qos: sensor_data
        rate: device
        fields:
          data: {unit: "1", desc: "STIM applied from this tick to the next, 0..1"}
      samples:
        topic: ~/samples
        type: std_msgs/msg/Float64MultiArray
        qos: batch
        rate: device / batch_size, during a trial only (last message of a trial may be shorter)
        fields:
          layout.dim[0]: {desc: "label 'sample', size = rows"}
          layout.dim[1]: {desc: "label = comma-joined column names (sample_columns [+ state_columns]), size = columns"}
          data: {desc: "row-major float64 rows"}
      state:
        topic: ~/state
        type: std_msgs/msg/String
        qos: latched
        rate: on every change (parameters, reset, trial start/end, hold/release, lift-off, landing) and every 100 device ticks
        fields:
          data: {desc: "JSON object, format hill-rig-state/1 (keys listed under state_keys)"}
      diagnostics:
        topic: /diagnostics
        type: diagnostic_msgs/msg/DiagnosticArray
        qos: diagnostics
        rate: 1 Hz wall clock, and at every trial end
        fields:
          status[0].name: {value: "rig: device loop"}
          status[0].values: {desc: "key/value: ticks, late_ticks (> 1 ms late), lateness_p50_s, lateness_p99_s, lateness_max_s, achieved_rate_hz, realtime_factor, stim_rejected, stim_clamped, commands_rejected, params_rejected, samples_published"}
      clock:
        topic: /clock
        type: rosgraph_msgs/msg/Clock
        qos: clock
        rate: every clock_period_ticks device ticks, only when realtime_factor = 0
        fields:
          clock: {unit: s, desc: "device clock (sim time starts at 0)"}
    subscriptions:
      stimulation:
        topic: ~/stimulation
        type: std_msgs/msg/Float64
        qos: command
        fields:
          data: {unit: "1", desc: "STIM in [0, 1], applied from the next tick on; NaN/inf rejected; out of range rejected or clamped (stim_out_of_range)"}
    services:
      trigger:
        name: ~/trigger
        type: std_srvs/srv/SetBool
        desc: "data=true: hold/lock the load (electromagnet); data=false: release. Isometric: hold answers success (always clamped), release is refused. Release with nothing held answers success=false. Applied before the next tick."
      reset:
        name: ~/reset
        type: std_srvs/srv/Trigger
        desc: "back to the configured start state (trial time 0, stimulation 0); aborts a running trial"
      start_trial:
        name: ~/start_trial
        type: std_srvs/srv/Trigger
        desc: "reset, then run the timed plan (plan.* parameters, plan.protocol_trial included: the trial command is those parameters, set atomically, plus this call) on the device clock from the next tick; answers at once ('trial N starts ...', N = the rig's trial id); the end is announced on ~/state (status done) after the last ~/samples message"
    # Not listed below (rclpy declares them): QoS overrides of the five 1 kHz publishers
    # (force, force_raw, encoder, encoder_counts, stimulation_applied), read-only,
    # qos_overrides./rig/<topic>.publisher.{reliability,history,depth,durability};
    # default = their profile above (QoSOverridingOptions.with_default_policies()).
    # The same for rig_analysis' velocity, acceleration and force publishers.
    # Remap for joint-state tools: --ros-args -r /rig/encoder:=/joint_states
    # (launch/rig.launch.py joint_states:=true). docs/ros-interface.md, Outputs.
    parameters:   # declared from here (ParameterDescriptor: description + unit, range, read_only)
      mode:               {type: string,  default: concentric, values: [isometric, concentric, quick_release], desc: "contraction mode (Fig. 3 trigger T: locked, released, released after full activation); refused while a trial runs"}
      load_kg:            {type: double,  default: 0.1, unit: kg, range: [0.0, 20.0], desc: "hanging mass, > 0 (unused in isometric mode); refused while a trial runs"}
      length_m:           {type: double,  default: 0.0, unit: m, range: [0.0, 0.2], desc: "MTC length (isometric) or start length; 0 = the mode's default (0.97 l_m0 concentric, l_m0 otherwise); must lie in the model's range (l_SEE0 + 0.4..1.9 l_CE,opt)"}
      variant:            {type: string,  default: none, values: [none, parallel_damping, serial_damping_constant, serial_damping_force_dependent, external_damping], desc: "model variant (Sects. 2.2.4-2.2.6, Fig. 11)"}
      coulomb_friction_N: {type: double,  default: 0.0, unit: N, range: [0.0, 100.0], desc: "model extension: dry friction on the load / reel"}
      series_compliance_m_per_N: {type: double, default: 0.0, unit: m/N, range: [0.0, 0.01], desc: "model extension: wire-and-reel compliance (concentric, quick_release)"}
      activation:         {type: string,  default: zajac, values: [zajac, hatze], desc: "activation dynamics: Eq. 1 (zajac) or length-dependent (hatze)"}
      activation_length_exponent: {type: double, default: 0.0, unit: "1", range: [-10.0, 10.0], desc: "model extension: Eq. 1 with both time constants scaled by (l_CE/l_CE,opt)^-k, the factor bounded to 0.3-3 (0 = Eq. 1; zajac activation only)"}
      params_file:        {type: string,  default: "", read_only: true, desc: "model parameter file (hill-rig-params/1); empty = config/table2.yaml"}
      transducer_noise_sd_N:    {type: double, default: from params_file, unit: N, read_only: true, range: [0.0, 100.0], desc: "strain-gauge amplifier noise SD"}
      transducer_resolution_N:  {type: double, default: from params_file, unit: N, read_only: true, range: [1.0e-9, 100.0], desc: "ADC step of the force reading"}
      transducer_range_N:       {type: double, default: from params_file, unit: N, read_only: true, range: [1.0e-3, 1.0e5], desc: "+/- range of the transducer (saturation)"}
      transducer_compliance_m_per_N: {type: double, default: from params_file, unit: m/N, read_only: true, range: [0.0, 1.0e-3], desc: "transducer compliance (isometric mechanics)"}
      encoder_counts_per_rev:   {type: integer, default: from params_file, read_only: true, range: [1, 1000000000], desc: "encoder counts per revolution of the reel"}
      reel_circumference_m:     {type: double, default: from params_file, unit: m, read_only: true, range: [1.0e-6, 10.0], desc: "reel circumference (count step = circumference / counts_per_rev)"}
      seed:               {type: integer, default: 0, range: [0, 2147483647], desc: "transducer noise seed; the trial with protocol index i (plan.protocol_trial) uses noise seed seed * 1000000 + i (without an index: i = the rig's trial id)"}
      realtime_factor:    {type: double,  default: 1.0, read_only: true, range: [0.0, 1000.0], desc: "device clock speed: 1 = wall clock, r > 0 = r times wall clock, 0 = as fast as possible (publishes /clock)"}
      rt_priority:        {type: integer, default: 0, read_only: true, range: [0, 99], desc: "realtime_factor > 0: SCHED_FIFO priority of the device-loop thread (0 = normal scheduling; needs CAP_SYS_NICE or an rtprio limit, else a warning and normal scheduling)"}
      batch_size:         {type: integer, default: 50, read_only: true, range: [1, 1000], desc: "samples per ~/samples message"}
      publish_states:     {type: bool,    default: false, read_only: true, desc: "append the true model states to ~/samples (debugging, tests)"}
      clock_period_ticks: {type: integer, default: 1, read_only: true, range: [1, 1000], desc: "publish /clock every this many ticks (realtime_factor = 0)"}
      pause_between_trials: {type: bool,  default: true, read_only: true, desc: "realtime_factor = 0 only: the device clock stands still while no trial runs"}
      stim_out_of_range:  {type: string,  default: reject, values: [reject, clamp], desc: "what happens to a finite STIM outside [0, 1] on ~/stimulation (NaN / inf are always rejected)"}
      plan.stim_on_s:       {type: double, default: 0.0, unit: s, range: [0.0, 600.0], desc: "timed plan: stimulation onset from trial start (on the 1 ms grid)"}
      plan.stim_duration_s: {type: double, default: 1.0, unit: s, range: [0.0, 600.0], desc: "timed plan: stimulation duration"}
      plan.stim_level:      {type: double, default: 1.0, unit: "1", range: [0.0, 1.0], desc: "timed plan: STIM while stimulating"}
      plan.release_s:       {type: double, default: -1.0, unit: s, range: [-1.0, 600.0], desc: "timed plan: release time (quick_release); < 0 = no timed release"}
      plan.duration_s:      {type: double, default: 1.2, unit: s, range: [0.001, 600.0], desc: "timed plan: record length; N = round(duration_s / 1 ms) samples"}
      plan.protocol_trial:  {type: integer, default: 0, range: [0, 2147483647], desc: "timed plan: index (1, 2, ...) of the trial in its protocol; it chooses the trial's transducer noise (noise seed = seed * 1000000 + index), so a trial re-run or resumed gets the noise it has in an uninterrupted run; 0 = none: the rig says so in its log and uses its own trial id (1, 2, ... since it started) instead"}

  experiment_client:
    executable: experiment_client
    publishers:
      progress:
        topic: ~/progress
        type: std_msgs/msg/String
        qos: latched
        rate: at every trial start and end
        fields:
          data: {desc: "JSON: trial, n_trials, condition, label, status, time_left_s"}
    uses:   # the rig interfaces it drives (nothing else)
      - rig/samples
      - rig/state
      - rig/start_trial
      - rig/reset
      - rig/trigger
      - rig/stimulation
      - rig/set_parameters_atomically

  rig_analysis:
    executable: analysis_node
    subscriptions:
      encoder:
        topic: /rig/encoder
        type: sensor_msgs/msg/JointState
        qos: sensor_data
        desc: "input when parameter input = encoder (default)"
      samples:
        topic: /rig/samples
        type: std_msgs/msg/Float64MultiArray
        qos: batch
        desc: "input when parameter input = samples (lossless)"
      state:
        topic: /rig/state
        type: std_msgs/msg/String
        qos: latched
        desc: "mode, load_kg, phase timeline (validity of the force estimate)"
    publishers:
      velocity:
        topic: ~/velocity
        type: geometry_msgs/msg/TwistStamped
        qos: sensor_data
        rate: one per input sample, delayed by the stated lag
        fields:
          header.stamp: {unit: s, desc: "device stamp of the sample the estimate is for (input stamp - lag)"}
          twist.linear.z: {unit: m/s, desc: "load velocity, + up"}
      acceleration:
        topic: ~/acceleration
        type: geometry_msgs/msg/AccelStamped
        qos: sensor_data
        rate: as velocity
        fields:
          accel.linear.z: {unit: m/s^2, desc: "load acceleration, + up"}
      force:
        topic: ~/force
        type: geometry_msgs/msg/WrenchStamped
        qos: sensor_data
        rate: as velocity (concentric and quick_release modes)
        fields:
          wrench.force.x: {unit: N, desc: "MTC tension m (g + a); NaN while invalid (load resting or held, or less than settle_s after lift-off / release)"}
    parameters:
      input: {type: string, default: encoder, values: [encoder, samples], read_only: true, desc: "encoder = /rig/encoder (sensor data, a lost sample restarts the estimate); samples = /rig/samples (lossless batches with trial and phase per sample)"}
      rig:   {type: string, default: /rig, read_only: true, desc: "fully qualified name of the rig node"}
      settle_s: {type: double, default: 0.01, unit: s, read_only: true, desc: "the force is marked valid from this long after lift-off / release on (the smoother's larger error right after an onset)"}
      lag_samples: {type: integer, default: from the smoother, read_only: true, desc: "stated lag: an estimate is for the input sample this many 1 ms samples back (set by the online smoother; published stamps are that sample's)"}

# Keys of the rig/state JSON (format hill-rig-state/1).
state_keys:
  format: "hill-rig-state/1"
  status: "idle | starting | running | done | aborted"
  trial: "id of the current / last trial (0 before the first)"
  k: "sample index in the trial (trial time k * 1 ms)"
  k_device: "device tick of this state"
  k_device0: "device tick of sample 0 of the current / last trial (null before the first)"
  epoch_ns: "device clock epoch: a sample's stamp is epoch_ns + k_device * 1 ms"
  stamp_s: "device clock, s"
  mode: "isometric | concentric | quick_release"
  load_kg: "kg (null in isometric mode)"
  length_m: "MTC (start) length, m"
  variant: "model variant"
  extensions: "{coulomb_friction_N, series_compliance_m_per_N, activation, activation_length_exponent}"
  phase: "clamped | held | resting | free"
  held: "bool"
  lifted_off: "bool"
  stim: "STIM applied now"
  plan: "{stim_on_s, stim_duration_s, stim_level, release_s, duration_s, n_samples} of the current / last trial"
  release_time_s: "trial time of the release (null if none yet)"
  lift_off_k: "first sample index with the load lifted off (null if none yet)"
  events: "[{k, event}] of the current trial: start, hold, release, lift_off, landing, stim, done"
  realtime_factor: "as the parameter"
  protocol_trial: "plan.protocol_trial of the current / last trial (null: it carried none)"
  config: "{params_file (the parameter file's name, no directory), params_sha256 (SHA-256 of its content), seed, noise_seed, l_m0_m, g_m_per_s2, instruments: {...}} for the recording's JSON"
