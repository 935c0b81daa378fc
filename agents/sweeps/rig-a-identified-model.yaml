# The identified model of rig-a (dahl_gym/data/scenarios/rig-a.yaml) that agents/sweeps/rig-a-identified*.yaml train around, committed
# so that agents/sweeps/identified-tight.yml reruns exactly. Made on 2026-12-17 by
# 'dahl-gym identify --backend sim --scenario dahl_gym/data/scenarios/rig-a.yaml --out runs/identification-tight/rig-a' (seed 0).
# dahl-gym identified model (docs/identification.md); load with --model or make_controller(..., model=)
format: dahl-gym-model/1
software: {dahl_gym: 0.1.0, numpy: 2.4.6, scipy: 1.17.1}
source: {backend: sim, scenario: dahl_gym/data/scenarios/rig-a.yaml, seed: 0}
arm:
  inertia_11:
    value: 0.382553160414032
    unit: kg m^2
    se: 0.0006816648933907251
    ci95: [0.3812159860225501, 0.3838903348055139]
  inertia_22:
    value: 0.022098403205815256
    unit: kg m^2
    se: 0.00013192453538116364
    ci95: [0.021839616062703973, 0.02235719034892654]
  coupling:
    value: 0.02133052538677347
    unit: kg m^2
    se: 0.00026121754875539654
    ci95: [0.020818113173399905, 0.021842937600147036]
  gravity_moment_1:
    value: 1.1666775035313228
    unit: kg m
    se: 0.00089479399943633
    ci95: [1.1649222486644537, 1.168432758398192]
  gravity_moment_2:
    value: 0.08852121705729396
    unit: kg m
    se: 0.0005637009948990714
    ci95: [0.08741544420300694, 0.08962698991158098]
  gravity: {value: 9.81, unit: m/s^2, source: fixed}
friction:
  joint1:
    sigma0:
      value: 2362.6620502931078
      unit: Nm/rad
      se: 15.694353610233145
      ci95: [2331.8571373611558, 2393.4669632250598]
    coulomb_positive:
      value: 1.6866185771868167
      unit: Nm
      se: 0.044272757400091636
      ci95: [1.595437126484634, 1.7778000278889994]
    coulomb_negative:
      value: 1.4425639227596851
      unit: Nm
      se: 0.038701019966779555
      ci95: [1.3628576801072274, 1.5222701654121429]
    viscous:
      value: 0.20681913346479744
      unit: Nm s/rad
      se: 0.00909605704172955
      ci95: [0.1880854533093123, 0.22555281362028257]
    static_ratio:
      value: 1.66570474748427
      unit: fs/fc
      se: 0.043596103528601056
      ci95: [1.575916891517292, 1.7554926034512481]
    stribeck_velocity:
      value: 0.08383465909465185
      unit: rad/s
      se: 0.00425764522831837
      ci95: [0.07506587460298406, 0.09260344358631964]
    bristle_damping:
      value: 1.6704978290568577
      unit: Nm s/rad
      se: 0.7945130053104851
      ci95: [0.11102589668401319, 3.229969761429702]
  joint2:
    sigma0:
      value: 3273.252719570064
      unit: Nm/rad
      se: 36.732081252040146
      ci95: [3201.154907014044, 3345.350532126084]
    coulomb_positive:
      value: 1.1048758773287073
      unit: Nm
      se: 0.01164494055566686
      ci95: [1.080892673309791, 1.1288590813476236]
    coulomb_negative:
      value: 0.9009477478442567
      unit: Nm
      se: 0.009728591610257133
      ci95: [0.8809113383589399, 0.9209841573295735]
    viscous:
      value: 0.2098384104807565
      unit: Nm s/rad
      se: 0.002754293544026082
      ci95: [0.20416583674123526, 0.21551098422027773]
    static_ratio:
      value: 1.5267123162100036
      unit: fs/fc
      se: 0.016160279792424882
      ci95: [1.4934295969542244, 1.5599950354657828]
    stribeck_velocity:
      value: 0.04580250836875494
      unit: rad/s
      se: 0.0015512823883534316
      ci95: [0.042607582483733836, 0.04899743425377605]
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
  fit_compute_s: 1.344
  ripple:
    joint1: {periods: 16, sin: 0.16288966772182384, cos: 0.011248692984870504, amplitude: 0.1632776069900403, p_value: 2.7990599528493556e-37}
    joint2: {periods: 16, sin: 0.060000214624698345, cos: 0.001888009936984934, amplitude: 0.060029912015028136,
      p_value: 8.633205672595863e-273}
validation:
  segment_s: [15.5, 20.499]
  torque_rms_nm: [0.1111461105494854, 0.04834175981825835]
  torque_rms_relative: [0.018652203400180208, 0.046640475451985276]
  open_loop_velocity_rms_rad_s: [0.18500557416999533, 0.40719573092885475]
  open_loop_velocity_rms_relative: [0.45708347579737507, 1.0553251287449426]
  open_loop_position_rms_rad: [0.05078343771745323, 0.161738680178876]
  rigid_body_check:
    identified_torque_rms_relative: [0.018652203400180208, 0.046640475451985276]
    nominal_torque_rms_relative: [0.024105720973954397, 0.06465266680640508]
    used: identified
