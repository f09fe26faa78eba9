# The nominal tracking design with one stage-1 integral weight per tracked channel (`heli-lmi --config`,
# ros__parameters format): after the scalar search, a bounded 1-D search on each log q_j in turn minimises
# the stage-2 tracking cost under the same authority cones. Start-up about 15 s instead of about 1 s.
/**:
  ros__parameters:
    design: tracking
    integral_weight_search: per_channel
