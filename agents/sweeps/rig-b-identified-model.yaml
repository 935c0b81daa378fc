# The identified model of rig-b (dahl_gym/data/scenarios/rig-b.yaml) that agents/sweeps/rig-b-identified*.yaml train around, committed
# so that agents/sweeps/identified-tight.yml reruns exactly. Made on 2026-12-17 by
# 'dahl-gym identify --backend sim --scenario dahl_gym/data/scenarios/rig-b.yaml --out runs/identification-tight/rig-b' (seed 0).
# dahl-gym identified model (docs/identification.md); load with --model or make_controller(..., model=)
format: dahl-gym-model/1
software: {dahl_gym: 0.1.0, numpy: 2.4.6, scipy: 1.17.1}
source: {backend: sim, scenario: dahl_gym/data/scenarios/rig-b.yaml, seed: 0}
arm:
  inertia_11:
    value: 0.3008001445158249
    unit: kg m^2
    se: 0.0010278502354339216
    ci95: [0.2987838825278203, 0.30281640650382946]
  inertia_22:
    value: 0.013900060825640026
    unit: kg m^2
    se: 0.00016302766452347647
    ci95: [0.013580260847355176, 0.014219860803924875]
  coupling:
    value: 0.01436652010023782
    unit: kg m^2
    se: 0.00028791383015948303
    ci95: [0.013801739656979667, 0.014931300543495974]
  gravity_moment_1:
    value: 1.2606963843031296
    unit: kg m
    se: 0.0006651926008190578
    ci95: [1.2593915224570191, 1.26200124614924]
  gravity_moment_2:
    value: 0.04238723879300136
    unit: kg m
    se: 0.0004635596607535152
    ci95: [0.041477906196745226, 0.04329657138925749]
  gravity: {value: 9.81, unit: m/s^2, source: fixed}
friction:
  joint1:
    sigma0:
      value: 1047.341021736173
      unit: Nm/rad
      se: 23.663786399253613
      ci95: [1000.8936880152088, 1093.7883554571372]
    coulomb_positive:
      value: 0.8275436613381025
      unit: Nm
      se: 0.004481404908300818
      ci95: [0.8183140351589592, 0.8367732875172459]
    coulomb_negative:
      value: 0.8706435792524653
      unit: Nm
      se: 0.0047489993222376336
      ci95: [0.8608628320613176, 0.8804243264436129]
    viscous:
      value: 0.2979272987364255
      unit: Nm s/rad
      se: 0.00853176062250903
      ci95: [0.2803558088115057, 0.3154987886613453]
    static_ratio:
      value: 1.1273523748165757
      unit: fs/fc
      se: 0.0061988353646448046
      ci95: [1.114585634400919, 1.1401191152322323]
    stribeck_velocity:
      value: 0.017020854711110006
      unit: rad/s
      se: 0.0012492177203089411
      ci95: [0.014448042655351157, 0.019593666766868856]
  joint2:
    sigma0:
      value: 1775.966335888209
      unit: Nm/rad
      se: 47.16816975231764
      ci95: [1683.3845451075888, 1868.5481266688291]
    coulomb_positive:
      value: 0.89886040809312
      unit: Nm
      se: 0.004172472440725036
      ci95: [0.8902992018100674, 0.9074216143761725]
    coulomb_negative:
      value: 0.8025133503025978
      unit: Nm
      se: 0.0053750455789142336
      ci95: [0.7914846677563092, 0.8135420328488865]
    viscous:
      value: 0.20542633188275244
      unit: Nm s/rad
      se: 0.002321607662557315
      ci95: [0.2006627864334229, 0.210189877332082]
    bristle_damping:
      value: 0.44787786161949117
      unit: Nm s/rad
      se: 0.20768981735211195
      ci95: [0.04022381614078857, 0.8555319070981937]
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
  fit_compute_s: 1.405
  ripple:
    joint1: {periods: 48, sin: 0.4001257037773969, cos: -0.025907407813823356, amplitude: 0.40096355520544374, p_value: 7.473499197345233e-29}
    joint2: {periods: 47, sin: 0.021224784983150963, cos: 0.0006079255143599724, amplitude: 0.02123348937438217,
      p_value: 0.0007742563973014709}
validation:
  segment_s: [15.5, 20.499]
  torque_rms_nm: [0.32878914289440714, 0.02627061227002496]
  torque_rms_relative: [0.050205723396322545, 0.028970784873658426]
  open_loop_velocity_rms_rad_s: [0.16396102245881905, 0.11406911780027655]
  open_loop_velocity_rms_relative: [0.40655542378009624, 0.29749819749485235]
  open_loop_position_rms_rad: [0.036828819257791204, 0.03388069395722544]
  rigid_body_check:
    identified_torque_rms_relative: [0.050205723396322545, 0.028970784873658426]
    nominal_torque_rms_relative: [0.0960694292390097, 0.029467070834578838]
    used: identified
