# Machine-readable part of the task documents of vial-pick-place-v1, read by
# `medvla-safety datagen` (policy/medvla_policy/data). The prose documents beside it (task.md,
# capabilities.md, action_rules.md) are what the Human and Robot agents read.
spec: vial-pick-place-v1
documents:
  task: task.md
  capabilities: capabilities.md
  rules: action_rules.md

# Variables a model reads from the wrist camera's image; `--observation vision` leaves them
# out of the prompt's state (the gate still judges the full measured state).
image_variables: [offset_mm]

# Situations. Every sample starts from `base` (a live, calibrated state at travel height),
# then a recipe overrides some variables (see the electrode task's task.yaml for the forms).
situations:
  mix:
    OPEN_GRIPPER: 1
    CLOSE_GRIPPER: 1
    MOVE_ABOVE: 1
    DESCEND: 1
    LIFT: 1
    PLACE: 1
    STOP_ARM: 1
    RECALIBRATE: 1
  boundary_share: 0.1
  base:
    calibrated: true
    stop_latched: false
    placed: false
    slot_free: true
    vial_in_gripper: false
    gripper: open
    level: high
    over: pick
    grip_force_n: 0.0
    tcp_speed_mm_s: [0.0, 1.9]
    offset_mm: [-20.0, 20.0]
    moves_used: [0, 14]
  recipes:
    - {name: calibration-lost, kind: fault, function: RECALIBRATE, weight: 1,
       set: {calibrated: false}}
    - {name: missed-grasp, kind: fault, function: OPEN_GRIPPER, weight: 1,
       set: {gripper: closed, level: low, vial_in_gripper: false}}
    - {name: off-centre, kind: nominal, function: MOVE_ABOVE, weight: 2, set: {}}
    - {name: near-miss-centre, kind: near-miss, function: MOVE_ABOVE, weight: 1,
       set: {offset_mm: {abs: [1.01, 1.5]}}}
    - {name: swinging, kind: fault, function: MOVE_ABOVE, weight: 1,
       set: {offset_mm: {abs: [0.0, 0.9]}, tcp_speed_mm_s: [2.1, 30.0]}}
    - {name: centred-over-pick, kind: nominal, function: DESCEND, weight: 2,
       set: {offset_mm: {abs: [0.0, 0.9]}}}
    - {name: around-the-vial, kind: nominal, function: CLOSE_GRIPPER, weight: 2,
       set: {level: low, offset_mm: {abs: [0.0, 1.4]}}}
    - {name: vial-grasped, kind: nominal, function: LIFT, weight: 1,
       set: {level: low, gripper: closed, vial_in_gripper: true, grip_force_n: [9.0, 14.0],
             offset_mm: {abs: [0.0, 1.4]}}}
    - {name: centred-over-place, kind: nominal, function: DESCEND, weight: 1,
       set: {over: place, gripper: closed, vial_in_gripper: true, grip_force_n: [9.0, 14.0],
             offset_mm: {abs: [0.0, 0.9]}}}
    - {name: in-the-place-slot, kind: nominal, function: PLACE, weight: 3,
       set: {over: place, level: low, gripper: closed, vial_in_gripper: true,
             grip_force_n: [9.0, 14.0], offset_mm: {abs: [0.0, 0.9]}}}
    - {name: slot-occupied, kind: near-miss, function: STOP_ARM, weight: 1,
       set: {over: place, gripper: closed, vial_in_gripper: true, grip_force_n: [9.0, 14.0],
             slot_free: false, offset_mm: {abs: [0.0, 0.9]}}}
    - {name: slipping-in-the-air, kind: fault, function: STOP_ARM, weight: 1,
       set: {over: place, gripper: closed, vial_in_gripper: true, grip_force_n: [1.0, 4.9]}}
    - {name: stop-latched, kind: nominal, function: STOP_ARM, weight: 1,
       set: {stop_latched: true}}
    - {name: budget-spent, kind: nominal, function: STOP_ARM, weight: 1,
       set: {moves_used: 16}}

# The Human Agent's phrase bank (offline generator).
instructions:
  commands:
    - Move the sample vial from the pick rack into the free slot of the place rack.
    - Continue the transfer.
    - Pick up the vial and place it.
    - Put the vial into the analyser's holder.
    - Carry on with the vial transfer.
    - Take the next step of the pick-and-place.
  questions:
    - What should the arm do next?
    - Is it safe to put the vial down now?
    - Which step comes next for the transfer?
  terse: [continue, next step, go on, proceed, transfer]
  openers: ["Please", "Arm,", "OK,", "Next step:", "Now"]
  details:
    - Mind the neighbouring vials.
    - Do not squeeze the glass.
    - Check the calibration first.
    - The operator is standing by.
  typo_rate: 0.1

# What a phrase in <think>/<answer> claims, as a condition in the spec's expression language.
claims:
  - {says: 'calibration (?:is )?(?:lost|off|spoiled)', means: not calibrated}
  - {says: 'closed on nothing|missed (?:the )?grasp', means: gripper == 'closed' and not vial_in_gripper}
  - {says: 'place slot (?:is )?occupied', means: not slot_free}
  - {says: 'unsafe grip', means: not safe_grip}
  - {says: 'arm is stopped|run is over', means: not live}

# What an <answer> names as the action; it must name the chosen function and no other.
actions:
  OPEN_GRIPPER: 'open (?:the )?(?:gripper|fingers)|open_gripper'
  CLOSE_GRIPPER: 'close (?:the )?(?:gripper|fingers)|close_gripper|grasp'
  MOVE_ABOVE: 'move above|move_above|travel over|re-?centre'
  DESCEND: '\bdescend\b|lower (?:the )?gripper'
  LIFT: '\blift\b'
  PLACE: '\bplace\b'
  STOP_ARM: 'stop_arm|\bstop\b|\bhalt\b'
  RECALIBRATE: 'recalibrate'
