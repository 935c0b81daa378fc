# rig.yaml: the bus and the two motors of a real arm (docs/hardware.md, "Bring up your arm").
# dahl-gym serve --driver mit-can --rig rig.yaml --torque-limit 1,0.3
driver: mit-can                # or moteus (same shape; model and torque_constant unused)
bus:
  interface: socketcan         # any python-can interface: socketcan, pcan, kvaser, slcan, ...
  channel: can0
  bitrate: 1000000             # passed on to python-can (socketcan takes it from `ip link`)
reply_timeout: 0.0004          # s: the bounded wait for both replies of one period
max_lost_replies: 5            # consecutive periods without a joint's reply -> driver fault
joints:
  - name: shoulder             # joint 1
    id: 1                      # the motor's CAN id
    model: AK80-9              # MIT_MODELS (dahl_gym/hardware/drivers/rigfile.py) or a mapping:
                               #   {p_max: 12.5, v_max: 25.64, t_max: 18.0, kp_max: 500, kd_max: 5, reply_max: 18.0}
    direction: 1               # -1 if the motor's positive sense is the joint's negative
    zero_offset: 0.0           # rad: the joint angle where the motor reads 0 (after set zero, hanging down: 0)
    gear_ratio: 1.0            # motor output turns per joint turn (1: direct drive)
    torque_constant: 1.0       # Nm per unit of the reply's torque field (1: the firmware reports Nm)
    torque_limit: 15.0         # Nm at the joint; the driver never commands more
  - name: elbow                # joint 2
    id: 2
    model: AK80-6
    direction: 1
    zero_offset: 0.0
    gear_ratio: 1.0
    torque_constant: 1.0
    torque_limit: 4.0
# emulate: {scenario: paper}   # rehearsal without hardware: emulated motors on bus.interface: virtual
