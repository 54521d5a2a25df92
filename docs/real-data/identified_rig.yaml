# Lumped torsional rig identified from a measured record by
# drillsim_ros.diagnosis.rig_id (generated file: do not edit, regenerate).
# Source record: /work/shared/data/ufrj-lab-rig-175.csv
# identified 1-DOF lumped rig: held-out R^2 0.825, natural frequency 5.05 Hz
type: lumped
name: identified_rig
inertias_kg_m2: [0.0035027065459679197]
stiffnesses_nm_rad: [3.5213830448167007]
dampings_nm_s_rad: [0.03982513472319105]
top_drive: {time_constant_s: 0.05, max_acceleration_rad_s2: 100.0}
law: {model: eq12+eq13, b0: 1.3111025207635953, b1: 938.0, b2: 0.11510498920985746,
  b3: 0.00244172963035765, b4: 1.0, b5: 2.0, beta1: 0.05637187326360055, beta2: 0.2533081971156869,
  wob_ref_n: 567.4693117614326, speed_scale: 9.549296585513721, accel_scale: 1.0}
operating_point: {speed_rad_s: 7.879855550721539, wob_n: 567.4668558305085}
identification:
  criterion: held-out RMSE of the bit-torque equation of motion on 5 time-blocked
    folds (2-s offset windows; R^2 about each window's mean)
  heldout_rmse_nm: 0.2795721752228293
  heldout_r2: 0.8249246653808917
  selection: '1 DOF selected: 2 DOF lowers the held-out torque RMSE by 25.3 % (5/5
    folds better; physical: parameters at a bound: J2 (held at its lower bound 3.5e-06
    kg m^2; unconstrained -0.000233)) (needs > 5 % and >= 4 folds)'
  params: {J_kg_m2: 0.0035027065459679197, k_nm_rad: 3.5213830448167007, c_nm_s_rad: 0.03982513472319105,
    natural_frequency_hz: 5.04632118843474, damping_ratio: 0.17929523450049914}
  law: extended
  law_choice: 'law with the lower low-passed bit-speed RMSE over the record: baseline
    4.73 rad/s, extended 4.63 rad/s; config law: the lowest RMSE among laws that stick-slip
    live at the operating point (baseline: SS 1.18, stick fraction 0.121, extended:
    SS 1.2, stick fraction 0.129)'
