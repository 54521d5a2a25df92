# The paper's rig with its model 1: the reversible law (Eq. 12, H = 0), 120 RPM, 245 kN.
name: paper_rig_reversible
description: "Paper's rig (Sec. 4), reversible law (model 1), 120 RPM, 245 kN; 60 s off, 90 s on"
sim_parameters:
  model: reversible
initial: {speed_rpm: 120.0, wob_kn: 245.0}
phases:
  - {name: "off", duration_s: 60.0, controller_on: false}
  - {name: "on", duration_s: 90.0, controller_on: true}
