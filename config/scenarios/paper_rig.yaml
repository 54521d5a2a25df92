# The paper's rig (Ritto et al., Sec. 4): hysteretic law model 2 (beta1 = 0.14), 120 RPM, 245 kN.
# Without control it sticks and slips (SS ~ 1.2); the controller is switched on after 60 s.
name: paper_rig
description: "Paper's rig (Sec. 4): hysteretic beta1 = 0.14, 120 RPM, 245 kN; 60 s off, 90 s on"
sim_parameters:
  model: hysteretic
  beta1: 0.14
initial: {speed_rpm: 120.0, wob_kn: 245.0}
phases:
  - {name: "off", duration_s: 60.0, controller_on: false}
  - {name: "on", duration_s: 90.0, controller_on: true}
