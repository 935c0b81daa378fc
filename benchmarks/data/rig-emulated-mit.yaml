# The real-time rehearsal of benchmarks.hardware_timing (docs/results/hardware-timing.md): two
# emulated MIT-protocol motors in a process of their own, at the driver's derived reply_timeout
# (a stall of the emulator process on a shared VM is 20+ silent periods: max_lost_replies 50).
# python -m benchmarks.hardware_timing --rt --rig benchmarks/data/rig-emulated-mit.yaml
driver: mit-can
bus: {interface: virtual, channel: dahl-gym-benchmark-mit}
max_lost_replies: 50            # measure, do not trip (the benchmark prints the lost replies)
emulate: {scenario: paper, process: true}
joints:
  - {id: 1, model: {p_max: 12.5, v_max: 10.0, t_max: 15.0}}
  - {id: 2, model: {p_max: 12.5, v_max: 10.0, t_max: 4.0}}
