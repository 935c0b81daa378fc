# Training (and validation) rigs for a lab that has identified its arm: the `randomized`
# ranges drawn around the IDENTIFIED model of rig-b instead of the paper's (mismatch
# errors, including the payload, relative to the identified rigid body and Dahl numbers;
# the lab-like effects, Stribeck, position-dependent and drifting friction, ripple, sensing
# and actuation, drawn from the same ranges as `randomized`). What a lab with a real arm
# can do: identify it, then train around its own model. The model file is the committed
# output of `dahl-gym identify --backend sim --scenario dahl_gym/data/scenarios/rig-b.yaml` (see its header).
name: rig-b-identified-randomized
base: randomized
base_model: rig-b-identified-model.yaml
description: >-
  Per-episode draws of the randomized ranges around the identified model of rig-b
  (agents/sweeps/rig-b-identified-model.yaml).
