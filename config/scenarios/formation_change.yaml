# A formation change: the rock's b0 (Eq. 12) steps through the sim parameter rock_strength_factor
# at 120 RPM, 150 kN (hysteretic beta1 = 0.14). Soft rock (x0.5) drills without stick-slip open
# loop (the start-up transient decays to SS ~ 0.28 by 60 s; 0.07 at steady state), hard rock (x1.3)
# sticks and slips (SS > 1); the controller is switched on in the hard rock, then the rock gets
# harder still (x1.6).
name: formation_change
description: "Rock b0 x0.5 -> x1.3 (off) -> on -> x1.6 at 120 RPM, 150 kN (beta1 = 0.14)"
sim_parameters:
  model: hysteretic
  beta1: 0.14
  rock_strength_factor: 0.5
initial: {speed_rpm: 120.0, wob_kn: 150.0}
phases:
  - {name: "soft_rock_off", duration_s: 60.0, controller_on: false}
  - {name: "hard_rock_off", duration_s: 50.0, controller_on: false, rock_strength_factor: 1.3}
  - {name: "hard_rock_on", duration_s: 60.0, controller_on: true}
  - {name: "harder_rock_on", duration_s: 40.0, controller_on: true, rock_strength_factor: 1.6}
