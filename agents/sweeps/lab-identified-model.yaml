# The identified model of the lab rig that agents/sweeps/lab-identified.yaml trains around, committed so
# that the sweeps and the README numbers built on it rerun exactly (a small input artifact). Made on
# 2026-12-17 by 'dahl-gym identify --backend sim --scenario lab --out runs/identification/lab' (commit
# df7d833's identification); a rerun with later identification code may differ in the last digits.
# dahl-gym identified model (docs/identification.md); load with --model or make_controller(..., model=)
format: dahl-gym-model/1
software: {dahl_gym: 0.1.0, numpy: 2.4.6, scipy: 1.17.1}
source: {backend: sim, scenario: lab, seed: 0}
arm:
  inertia_11:
    value: 0.31935724751066824
    unit: kg m^2
    se: 0.004093357689973431
    ci95: [0.3113275937448982, 0.32738690127643827]
  inertia_22:
    value: 0.017157433321134508
    unit: kg m^2
    se: 0.0004717633691705833
    ci95: [0.016232008083293267, 0.018082858558975748]
  coupling:
    value: 0.015474851344305984
    unit: kg m^2
    se: 0.0008571998234323363
    ci95: [0.013793342345690832, 0.01715636034292114]
  gravity_moment_1:
    value: 1.2426503227314833
    unit: kg m
    se: 0.0011567544988055618
    ci95: [1.2403811982569335, 1.2449194472060332]
  gravity_moment_2:
    value: 0.05846880537632704
    unit: kg m
    se: 0.00033822292164629206
    ci95: [0.057805337103539835, 0.05913227364911424]
  gravity: {value: 9.81, unit: m/s^2, source: fixed}
friction:
  joint1:
    sigma0:
      value: 1316.5236681146964
      unit: Nm/rad
      se: 3.097027891139574
      ci95: [1310.4448147318992, 1322.6025214974936]
    coulomb_positive:
      value: 1.359985074483035
      unit: Nm
      se: 0.010901495347581888
      ci95: [1.3375330245320294, 1.3824371244340408]
    coulomb_negative:
      value: 1.0586025748981454
      unit: Nm
      se: 0.00896886614946055
      ci95: [1.0401308492888472, 1.0770743005074435]
    viscous:
      value: 0.2434472120079591
      unit: Nm s/rad
      se: 0.038575144662127005
      ci95: [0.16400021439827298, 0.32289420961764526]
    static_ratio:
      value: 1.3408686049667826
      unit: fs/fc
      se: 0.010381265378046567
      ci95: [1.3194879886943327, 1.3622492212392325]
    stribeck_velocity:
      value: 0.026493740110475728
      unit: rad/s
      se: 0.0007737487754070087
      ci95: [0.02490017467737934, 0.028087305543572114]
    bristle_damping:
      value: 1.8365781535428545
      unit: Nm s/rad
      se: 0.1544332048784407
      ci95: [1.5334563080543737, 2.1396999990313352]
  joint2:
    sigma0:
      value: 2050.256699470885
      unit: Nm/rad
      se: 10.50217436517958
      ci95: [2029.6430077604732, 2070.870391181297]
    coulomb_positive:
      value: 1.1713437736120307
      unit: Nm
      se: 0.0027387466127782073
      ci95: [1.1657032193767916, 1.1769843278472698]
    coulomb_negative:
      value: 1.5481581662620514
      unit: Nm
      se: 0.0038587633997476866
      ci95: [1.5402108942743176, 1.5561054382497852]
    viscous:
      value: 0.1302148831812255
      unit: Nm s/rad
      se: 0.007317877442371619
      ci95: [0.11514343246433746, 0.14528633389811355]
    static_ratio:
      value: 1.3382671234097172
      unit: fs/fc
      se: 0.0036314208516827337
      ci95: [1.3307880721644043, 1.34574617465503]
    stribeck_velocity:
      value: 0.027652700178865883
      unit: rad/s
      se: 0.0006189567646175082
      ci95: [0.026377934859648677, 0.028927465498083088]
    bristle_damping:
      value: 0.5290177037154725
      unit: Nm s/rad
      se: 0.1420824458498666
      ci95: [0.2501379561156664, 0.8078974513152786]
experiments:
  friction:
    data: data/friction.csv
    speeds_rad_s: [0.005, 0.007670637023171957, 0.01176773446825126, 0.01805320393820497, 0.027695914903053766,
      0.042489062049196814, 0.0651836344868839, 0.1, 0.15341274046343906, 0.23535468936502515, 0.36106407876409946,
      0.5539182980610754, 0.8497812409839359, 1.303672689737678, 2.0]
    settle_travel_rad: 0.008
    min_plateaus_per_direction: 12
  presliding: {data: data/presliding.csv}
  rigid-body: {data: data/rigid_body.csv, filter: 'Butterworth 4th order, zero-phase (filtfilt), 10 Hz, central
      differences; torque through the same filter', covariance: 'Newey-West, 30 lags at 100 Hz'}
  fit_compute_s: 2.895
  ripple:
    joint1: {periods: 32, sin: 0.24389479590611005, cos: -0.002142213369626734, amplitude: 0.24390420362963014,
      p_value: 7.266351221169121e-246}
    joint2: {periods: 31, sin: 0.042891053041241696, cos: 0.0013809362357782315, amplitude: 0.04291327785049627,
      p_value: 3.974904101686388e-138}
validation:
  segment_s: [15.5, 20.499]
  torque_rms_nm: [0.1962687897679699, 0.1897504583517527]
  torque_rms_relative: [0.033269274598482876, 0.15140795219650935]
  open_loop_velocity_rms_rad_s: [0.15980263444738063, 0.3706035159378001]
  open_loop_velocity_rms_relative: [0.33995620572936613, 0.8792257203434907]
  open_loop_position_rms_rad: [0.031870766317363936, 0.30581740735012586]
