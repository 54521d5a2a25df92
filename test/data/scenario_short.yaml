# Small scenario for the sim's tests (3.5 s of sim time): off -> on -> ramp + formation change.
name: test_short
description: "test: 1 s controller off, 1 s on, 1.5 s on with a 130 RPM ramp and rock factor 1.5"
sim_parameters:
  model: hysteretic
  beta1: 0.14
initial: {speed_rpm: 120.0, wob_kn: 245.0}
phases:
  - {name: "off", duration_s: 1.0, controller_on: false}
  - {name: "on", duration_s: 1.0, controller_on: true}
  - name: "harder"
    duration_s: 1.5
    controller_on: true
    speed_rpm: 130.0
    speed_ramp_s: 0.5
    wob_kn: 200.0
    rock_strength_factor: 1.5
