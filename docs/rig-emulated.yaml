# A rehearsal without hardware (docs/hardware.md, "Bring up your arm", step 2): two emulated
# MIT-protocol motors on python-can's virtual bus, driven by the simulated paper arm.
# dahl-gym serve --driver mit-can --rig docs/rig-emulated.yaml --mode lockstep
driver: mit-can
bus: {interface: virtual, channel: dahl-gym-rehearsal}
reply_timeout: 0.05           # s; generous for lockstep; for real time omit it and add process: true to emulate
                              # (benchmarks/data/rig-emulated-mit.yaml is that file)
max_lost_replies: 5
emulate: {scenario: paper}
joints:                       # a firmware whose ranges fit the paper's arm (|qdot| < 10 rad/s, 15 / 4 Nm)
  - {id: 1, model: {p_max: 12.5, v_max: 10.0, t_max: 15.0}}
  - {id: 2, model: {p_max: 12.5, v_max: 10.0, t_max: 4.0}}
