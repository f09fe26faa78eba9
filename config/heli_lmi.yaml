# Parameters of every heli_lmi_ros node and of `heli-lmi --config`, in the ros__parameters format.
# Each node declares only the parameters it uses; ranges and meanings: README "Parameters".
/**:
  ros__parameters:
    # model and synthesis (synthesis_node; model_file also controller_node and plant_sim_node)
    model_file: ""                 # empty: the packaged Raptor 90 SE-class model (config/raptor90se_hover.yaml)
    mode: certified                # certified | paper
    tau1: 0.0                      # 1/s; 0 = search in [tau1_min, tau1_max] (certified); paper mode needs > 0 (paper: 14)
    tau1_min: 0.05
    tau1_max: 10.0
    invariant_scale: 0.05          # certified: arbitrary references proven saturation-free inside this fraction of E(R)
    lambda_split: 0.5
    reference_bounds: [10.0, 4.0, 4.0, 0.7853981633974483]   # eq. 25: |u|<=10, |v|<=4, |w|<=4 m/s, |psi|<=pi/4 rad
    tracked_states: [u, v, w, psi]
    error_weight: [1.0]
    integral_weight: [1.0]
    control_weight: [0.0]
    solver: CLARABEL
    design: tracking               # certified mode: tracking (H2 + decay LMI, convex L program) | hinf (L2-gain SDP)
    design_model: packaged         # packaged (the model file's derivatives) | nonlinear_hover (its nonlinear model, linearised)
    authority_margin: 0.8          # tracking design: exact worst |u_i| over step targets c^T R c <= 1 from trim
    integral_weight_search: scalar # tracking/robust: one integral weight q ('scalar') or one per channel ('per_channel')
    reference_omega: [2.0]         # rad/s (reference_node; certificates)
    feedforward_lags: [0.0, 0.05, 0.1, 0.2, 0.4]   # s, sampled tracking design: taps sum_j L_j r(t - lag_j)
    sampled_control_weight: [6.0, 8.0, 6.0, 10.0]  # sampled tracking design: stage-1 w_u per input, margin search start
    gains_file: ""                 # synthesis_node: a gains file (heli-lmi synth --out) re-certified instead of solving
    # actuators of the loop that flies (design, certificates, plant_sim_node, embedded run, campaign)
    servo_omega: [36.0, 36.0, 36.0, 44.0]   # rad/s per input [lon lat col ped]; 0 = no servo (X-Cell .60 servos)
    servo_damping: [0.5, 0.5, 0.5, 0.6]
    servo_rate_limit: [0.0]        # normalised command per s per input; 0 = none
    actuator_delay: 0.03           # s, transport delay controller output -> servos
    computation_delay: -1.0        # s; negative: one control period (timer trigger) or 0.0025 s (state trigger)
    margin_gain_db: 6.0            # required loop-at-a-time GM, both ways (MIL-F-9490D)
    margin_phase_deg: 45.0         # required loop-at-a-time PM
    margin_disk_gain_db: 6.0       # required multiloop disk gain margin
    margin_delay: 0.02             # s, required extra common input delay
    # loop
    control_rate: 100.0            # Hz (controller_node, reference_node; plant_sim_node checks odom_rate against it)
    sim_rate: 500.0                # Hz (plant_sim_node)
    odom_rate: 0.0                 # Hz, plant: odometry + flapping every sim_rate/odom_rate steps; 0 = every step
    plant_model: linear            # linear | nonlinear (the 15-state model of the physical section, RK4 at sim_rate)
    trim_feedforward: false        # controller: trim-map feedforward at the reference velocity (nonlinear model's trims)
    trim_map_bounds: [10.0, 4.0, 4.0]  # m/s, controller: the trim map's body u, v, w half-widths (2 m/s grid)
    kinematic_compensation: false  # controller: cancel the rigid body's kinematic terms (runtime.kinematics)
    state_timeout: 0.1             # s
    flapping_timeout: 0.1          # s
    failsafe_command: [0.0, 0.0, 0.0, 0.0]
    disturbance_std: 0.0
    seed: 0
    # disturbances (plant_sim_node, embedded run), all off: doc/nonlinear.md
    wind_ned: [0.0, 0.0, 0.0]      # m/s, the air mass's velocity north, east, down
    turbulence_level: none         # none | light | moderate | severe (MIL-F-8785C low altitude, Dryden)
    turbulence_w20: 0.0            # m/s wind at 20 ft; > 0 overrides turbulence_level
    turbulence_altitude: 10.0      # m, for the scale lengths and intensities (10-1000 ft)
    turbulence_min_speed: 1.0      # m/s, floor of the gusts' convection speed (hover)
    turbulence_seed: 0
    odom_noise_std: [0.0]          # per channel [u v w p q r phi theta psi], m/s, rad/s, rad
    odom_bias: [0.0]
    odom_noise_seed: 0
    duration: 20.0                 # s (embedded run, reference_node scenario)
    scenario: paper                # paper | path to a scenario YAML (config/scenario_*.yaml) | "" (setpoints only)
    engage_on_start: false         # reference_node: false = hold until ~/engage; true = engage at once (simulation)
    initial_heading: 0.0           # rad, plant_sim_node: the simulated vehicle's heading at start
    # ROS only
    publish_clock: false           # plant_sim_node publishes /clock (launch argument use_sim_time)
    bag_path: ""                   # recorder_node; empty: heli_lmi_bag_<UTC time>
    flush_period: 1.0              # s, recorder_node chunk flush + fsync
    control_trigger: timer         # controller_node: timer | state (a command on each state arrival)
    executor: single_threaded      # controller_node: single_threaded | multi_threaded | events (rclpy.experimental)
    odom_frame_convention: ned     # plant_sim_node: ned (odom_ned/base_link_frd) | enu (REP-103 odom/base_link)
    # uncertainty set (design: robust, heli-lmi campaign; the +-20 % set: config/heli_lmi_robust.yaml)
    uncertainty_groups: ["force:Xu,Xa,Yv,Yb,Za,Zb,Zw,Zr", "moment:Lu,Lv,Lb,Lw,Mu,Mv,Ma,Mw,Nv,Np,Nw,Nr", "rotor_lag:tau_f", "rotor_coupling:Ab,Ba", "cyclic:Alon,Alat,Blon,Blat", "collective_pedal:Zcol,Ncol,Nped"]
    uncertainty_bounds: [0.0]      # relative bound per group in [0, 1); 0 = the nominal model only
    uncertainty_model_files: [""]  # further model files spanning the polytope ('' = none)
    uncertainty_servo_omega: 0.0   # every servo's omega times one s in [1 - d, 1 + d], d in [0, 1); 0 = exact
    uncertainty_actuator_delay: [0.0, 0.0]  # range [lo, hi] of actuator_delay, s; [0.0, 0.0] = exact
    campaign_samples: 1000         # heli-lmi campaign
    campaign_batch: 250
