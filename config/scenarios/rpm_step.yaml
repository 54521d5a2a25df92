# Speed steps with the controller on: the driller's reference goes 120 -> 80 -> 160 RPM at 245 kN
# (hysteretic beta1 = 0.14). Without control 80 RPM sticks harder than 120 RPM; 160 RPM also sticks
# at 245 kN (stability map boundary ~200 kN there). The controller must follow the reference steps
# (the top drive's 5 rad/s^2 limit) and keep the bit slipping.
name: rpm_step
description: "RPM steps 120 -> 80 -> 160 RPM at 245 kN (beta1 = 0.14): 40 s off, then on through the steps"
sim_parameters:
  model: hysteretic
  beta1: 0.14
initial: {speed_rpm: 120.0, wob_kn: 245.0}
phases:
  - {name: "off", duration_s: 40.0, controller_on: false}
  - {name: "on_120rpm", duration_s: 50.0, controller_on: true}
  - {name: "on_80rpm", duration_s: 50.0, controller_on: true, speed_rpm: 80.0}
  - {name: "on_160rpm", duration_s: 50.0, controller_on: true, speed_rpm: 160.0, speed_ramp_s: 5.0}
