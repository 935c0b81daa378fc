# The real-time rehearsal of benchmarks.hardware_timing (docs/results/hardware-timing.md): two
# emulated moteus boards in a process of their own, at the driver's derived reply_timeout.
# python -m benchmarks.hardware_timing --rt --rig benchmarks/data/rig-emulated-moteus.yaml
driver: moteus
bus: {interface: virtual, channel: dahl-gym-benchmark-moteus}
max_lost_replies: 50            # measure, do not trip (the benchmark prints the lost replies)
# the boards' watchdog off, as the server's is set to 1000 periods (measure, do not trip): with it
# (the driver's 10 ms), a stall of the server longer than 10 ms latches mode 11, a DRIVER fault,
# as on real boards (the 10^6-period soak: at 654 087 periods, a 15 ms stall of the server)
emulate: {scenario: paper, process: true, watchdog: false}
joints:
  - {id: 1, torque_limit: 15.0}
  - {id: 2, torque_limit: 4.0}
