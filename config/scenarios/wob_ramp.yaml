# A WOB ramp through the stick-slip boundary at 120 RPM (hysteretic beta1 = 0.14). Open loop the
# boundary lies between 120 and 140 kN (SS 0.22 -> 0.99, 200 s runs); the first phase ramps through it
# without control, then the controller is switched on and the WOB is raised further to 290 kN.
name: wob_ramp
description: "WOB ramp 60 -> 200 kN at 120 RPM without control (crosses the boundary ~130 kN), then on, ramp to 290 kN"
sim_parameters:
  model: hysteretic
  beta1: 0.14
initial: {speed_rpm: 120.0, wob_kn: 60.0}
phases:
  - {name: "off_ramp", duration_s: 70.0, controller_on: false, wob_kn: 200.0, wob_ramp_s: 40.0}
  - {name: "on", duration_s: 60.0, controller_on: true}
  - {name: "on_ramp", duration_s: 60.0, controller_on: true, wob_kn: 290.0, wob_ramp_s: 30.0}
