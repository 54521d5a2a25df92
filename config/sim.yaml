# Parameters of the real-time rig node `sim` (node name drillsim). SI units.
#   python -m drillsim_ros sim --ros-args --params-file config/sim.yaml
# Floats must be written with a decimal point (ROS parameter typing).
drillsim:
  ros__parameters:
    dt: 0.0005                       # read-only: the paper's step [s]
    publish_rate_hz: 100.0           # 2000.0 = every step
    real_time_factor: 1.0            # 0.0 = as fast as possible (ignored in lock-step)
    lockstep: false                  # true: wait for the controller after every control period
    lockstep_timeout_s: 2.0          # wall time per answer before proceeding (counted)
    lockstep_min_controllers: 1      # setpoint topics with a publisher needed to start
    lockstep_start_settle_s: 0.5     # wall time for discovery to settle before t = 0
    scenario: ""                     # config/scenarios/<name>.yaml or a path; "" = none
    exit_at_scenario_end: true
    model: hysteretic                # hysteretic (Eq. 12 + 13) | reversible (Eq. 12, H = 0)
    beta1: 0.14                      # Eq. 13 (paper model 2; 0.56 = model 3)
    beta2: 10.6
    rock_strength_factor: 1.0        # multiplies the law's b0 (formation change)
    scheme: implicit                 # implicit (default) | paper (Sec. 4 explicit Euler)
    initial_speed_rad_s: 12.566370614359172   # 120 RPM
    initial_wob_n: 245000.0
    string_config: ""                # drill-string YAML; "" = paper string (config/paper_string.yaml)
    record: ""                       # MCAP path or existing directory; "" = no recording
    record_overwrite: false          # replace an existing finished recording
    ss_window_s: 30.0                # rolling stick-slip severity window [s of sim time]
    min_speed_setpoint_rad_s: 0.0
    max_speed_setpoint_rad_s: 31.41592653589793   # 300 RPM
    max_wob_n: 500000.0
    max_catchup_s: 0.1               # wall-time backlog replayed before it is dropped [s]
    diagnostics_period_s: 1.0
    status_period_s: 10.0            # console status line [s of wall time]
