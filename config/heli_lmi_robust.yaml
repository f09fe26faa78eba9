# Robust set for `heli-lmi --config` (ros__parameters format): +-20 % on every stability and control derivative of the
# default model (config/raptor90se_hover.yaml) but the cyclic gains, +-10 %, one relative scale factor per group. With
# the cyclic gains at +-20 % too no K, L of this structure tracks within 1.5x of the nominal design (README, "How far
# any (K, L) of this structure gets"; benchmarks/robust_limits.py); set uncertainty_bounds: [0.2] for that set.
# tau_f is scaled through 1/tau_f (tau_f in [0.0833, 0.125] s) and has its own group, so (A, B) stays multi-affine in the 6 factors: 2^6 = 64 vertices,
# whose convex hull contains every model of the set. Derivatives that are 0 in the default model stay 0.
# `design: robust` synthesises one K, L for all 64 vertices (heli_lmi_ros/design/robust_checks.py).
/**:
  ros__parameters:
    design: robust                                      # certified mode; 'tracking' = nominal design
    authority_margin: 0.96                              # step-set worst |u_i| <= 0.96 at every vertex (goal <= 1)
    uncertainty_groups:
      - "force:Xu,Xa,Yv,Yb,Za,Zb,Zw,Zr"                 # force derivatives (Xa = -g, Yb = g: thrust-tilt, +-20 % too)
      - "moment:Lu,Lv,Lb,Lw,Mu,Mv,Ma,Mw,Nv,Np,Nw,Nr"    # moment derivatives (hub stiffness Lb, Ma; yaw Nv..Nr)
      - "rotor_lag:tau_f"                               # lumped rotor + flybar time constant, via 1/tau_f
      - "rotor_coupling:Ab,Ba"                          # flapping cross-coupling
      - "cyclic:Alon,Alat,Blon,Blat"                    # cyclic control derivatives
      - "collective_pedal:Zcol,Ncol,Nped"               # collective and pedal control derivatives
    uncertainty_bounds: [0.2, 0.2, 0.2, 0.2, 0.1, 0.2]  # relative bound per group (one value: all groups), in [0, 1)
    uncertainty_model_files: [""]                       # further model files spanning the polytope ('' = none)
    # the robust design and the campaign are made on the ideal loop (no servos, no delay); their certificates
    # still cover the sampled loop at control_rate
    servo_omega: [0.0]
    actuator_delay: 0.0
    computation_delay: 0.0
    campaign_samples: 1000
    campaign_batch: 250
