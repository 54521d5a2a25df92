# The paper's rig with its model 3: large hysteresis (beta1 = 0.56), 120 RPM, 245 kN.
name: paper_rig_h56
description: "Paper's rig (Sec. 4), hysteretic beta1 = 0.56 (model 3), 120 RPM, 245 kN; 60 s off, 90 s on"
sim_parameters:
  model: hysteretic
  beta1: 0.56
initial: {speed_rpm: 120.0, wob_kn: 245.0}
phases:
  - {name: "off", duration_s: 60.0, controller_on: false}
  - {name: "on", duration_s: 90.0, controller_on: true}
