# The real-time rehearsal of benchmarks.hardware_timing (docs/results/hardware-timing.md): two
# emulated moteus boards in a process of their own, at the driver's derived reply_timeout.
# python -m benchmarks.hardware_timing --rt --rig benchmarks/data/rig-emulated-moteus.yaml
driver: moteus
bus: {interface: virtual, channel: dahl-gym-benchmark-moteus}
max_lost_replies: 50            # measure, do not trip (the benchmark prints the lost replies)
emulate: {scenario: paper, process: true}
joints:
  - {id: 1, torque_limit: 15.0}
  - {id: 2, torque_limit: 4.0}
