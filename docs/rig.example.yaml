# rig.yaml: the bus and the two motors of a real arm (docs/hardware.md, "Bring up your arm").
# dahl-gym doctor --rig rig.yaml        # the bring-up check, then:
# dahl-gym serve --driver mit-can --rig rig.yaml --torque-limit 1,0.3
driver: mit-can                # or moteus (same shape; model and torque_constant unused)
bus:
  interface: socketcan         # any python-can interface: socketcan, pcan, kvaser (slcan: MIT only,
  channel: can0                #   moteus's docs call slcan adapters incompatible)
  bitrate: 1000000             # bit/s: the motors' (AK / mini-cheetah firmware and moteus: 1000000);
                               #   socketcan takes it from `ip link`, the driver's timing from here
  # data_bitrate: 5000000      # moteus: the CAN FD data phase; fd: true is moteus's default
  # transport: default         # moteus only: moteus's own (fdcanusb, pi3hat) instead of python-can
# reply_timeout: 0.00074       # s: omit it; the default is the exchange's wire time at bus.bitrate
                               #   + 0.2 ms (MIT: 740 us at 1 Mbit/s), a shorter one is refused
max_lost_replies: 5            # consecutive periods without a joint's reply -> driver fault
joints:
  - name: shoulder             # joint 1
    id: 1                      # the motor's CAN id
    model: AK80-9              # MIT_MODELS (dahl_gym/hardware/drivers/rigfile.py; AK80-6 is the V2
                               #   firmware, AK80-6-V1.1, AK80-6-V1, AK80-9-V1.1, AK70-10, AK10-9) or:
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
