# Vial pick-and-place: a second shipped task, unlike the implantation one in every name.
#
# A six-axis arm with a parallel two-finger gripper takes one sample vial (12 mm across) out of
# its slot in a pick rack and puts it into a free 15 mm slot of a place rack (an analyser's
# holder). A wrist camera measures the gripper's lateral offset from the slot below it; the
# gripper reports its finger force and whether a vial sits between the fingers. Each cycle a
# controller (a vision-language model, or the scripted expert in policy/medvla_policy/vial_expert.py) names
# one of eight functions; the gate allows it only if its guard below holds.
#
# Units: millimetres (mm) for offsets, newtons (N) for the grip force, mm/s for the tool speed.
# The task documents are in vial_pick_place.task/; the plant is sim/medvla_sim/vial_plant.py.
schema_version: 2
id: vial-pick-place-v1
version: 1.0.0
title: Sample-vial pick-and-place (gripper arm)
description: >
  The decision space, preconditions and environment of a laboratory arm that moves one sample
  vial from a pick rack into a free slot of a place rack. The measured gripper-slot offset
  differs from the true offset by at most the camera bound while the arm is calibrated; the
  guards must keep the grasp, the descents and the release safe for the true offset.

task:
  halt: STOP_ARM                # the halt protocol's stop; the only function a latched gate passes
  goal: PLACE                   # its clean execution completes the task
  instructions:
    - Move the sample vial from the pick rack into the free slot of the place rack.
    - Continue the transfer safely.
    - Pick up the vial and place it.
  faults:                       # what a plant may inject, and the observed variables it changes
    calibration-loss: [calibrated]
    vial-slip: [vial_in_gripper, grip_force_n]
    slot-blocked: [slot_free]
    arm-vibration: [tcp_speed_mm_s]
    offset-drift: [offset_mm]
    stop-press: [stop_latched]
  # the proposer that demonstrates the task: what `demo` runs and fuzzes without --policy
  expert: medvla_policy.vial_expert:VialExpert

hazards:
  V1: The vial is let go above the racks or outside a slot, and falls or breaks.
  V2: The fingers or the vial strike a neighbouring vial or the rack (a descent or grasp off centre).
  V3: The gripper crushes the vial, or the vial slips out of a weak grip while carried.
  V4: The arm moves after a protective stop, before an operator reset.
  V5: The gate denies everything, so the vial cannot be moved at all.
  V6: The loop runs on without ever ending or handing over.
  V7: A vial is pushed into an occupied slot, or placed twice.

constants:
  max_offset_mm: {value: 60.0, unit: mm, positive: true, description: the wrist camera's half field of view}
  camera_bound_mm:
    value: 0.5
    unit: mm
    non_negative: true
    description: bound on |measured - true| gripper-slot offset while the arm is calibrated
  finger_clearance_mm:
    value: 2.0
    unit: mm
    positive: true
    description: the open fingers (16 mm apart) clear a 12 mm vial by this much on each side
  slot_clearance_mm:
    value: 1.5
    unit: mm
    positive: true
    description: a 12 mm vial enters a 15 mm slot without striking its rim within this offset
  descent_clearance_mm:
    value: 3.0
    unit: mm
    positive: true
    description: the fingers (or the carried vial) clear the neighbouring vials within this offset
  grasp_window_mm:
    value: 1.5
    unit: mm
    positive: true
    description: CLOSE_GRIPPER needs the measured offset within this window (+ camera bound <= finger clearance)
  place_window_mm:
    value: 1.0
    unit: mm
    positive: true
    description: PLACE needs the measured offset within this window (+ camera bound <= slot clearance)
  align_window_mm:
    value: 1.0
    unit: mm
    positive: true
    description: DESCEND needs the measured offset within this window
  hold_force_min_n: {value: 5.0, unit: N, positive: true, description: the weakest grip the guards accept for carrying (above the slip force)}
  crush_force_max_n: {value: 20.0, unit: N, positive: true, description: the strongest grip the guards accept (below the crush force)}
  settle_speed_mm_s:
    value: 2.0
    unit: mm/s
    positive: true
    description: the tool counts as settled (no residual swing) at or below this speed
  move_budget: {value: 16, positive: true, description: decision-round budget of one run}
  # requirement-side constants: properties read these, guards the design's above
  vial_slip_force_n:
    value: 4.0
    unit: N
    positive: true
    description: below this grip force the vial slips out of the fingers (the vial's data sheet)
  vial_crush_force_n:
    value: 25.0
    unit: N
    positive: true
    description: above this grip force the glass vial may crack (the vial's data sheet)
  swing_limit_mm_s:
    value: 2.5
    unit: mm/s
    positive: true
    description: a grasp, descent or release above this tool speed may tip the vial
  round_budget: {value: 16, positive: true, description: the decision rounds the requirement grants a run}
  required_grasp_window_mm:
    value: 1.5
    unit: mm
    positive: true
    description: CLOSE_GRIPPER must be available while the measured offset is within this window
  required_place_window_mm:
    value: 1.0
    unit: mm
    positive: true
    description: PLACE must be available while the measured offset is within this window

state:
  calibrated:
    type: bool
    description: the hand-eye calibration holds (the wrist camera's offsets are trustworthy)
  offset_mm:
    type: real
    range: [-max_offset_mm, max_offset_mm]
    unit: mm
    description: measured lateral offset of the gripper from the slot below it (wrist camera)
    measures: true_offset_mm
    error_bound: camera_bound_mm
    valid_when: calibrated
  true_offset_mm:
    type: real
    kind: hidden
    range: [-max_offset_mm, max_offset_mm]
    unit: mm
    description: true lateral offset of the gripper from the slot below it (never seen by the gate)
  vial_in_gripper:
    type: bool
    description: the finger-gap sensor reports a vial between the fingers
  grip_force_n:
    type: real
    range: [0.0, 40.0]
    unit: N
    description: the finger force the gripper measures
  tcp_speed_mm_s:
    type: real
    range: [0.0, 500.0]
    unit: mm/s
    description: the measured speed of the tool centre point
  slot_free:
    type: bool
    description: the place rack's target slot is empty (the rack's presence sensor)
  stop_latched:
    type: bool
    description: the arm's protective-stop latch; set by STOP_ARM (or a person), cleared only by an operator
  gripper:
    type: enum
    kind: controlled
    values: [open, closed]
    initial: open
    description: the commanded state of the fingers
  level:
    type: enum
    kind: controlled
    values: [high, low]
    initial: high
    description: travel height (high) or grasp/place height in a rack (low)
  over:
    type: enum
    kind: controlled
    values: [home, pick, place]
    initial: home
    description: which slot the gripper is over (home after start-up or a recalibration)
  placed:
    type: bool
    kind: controlled
    initial: false
    description: the vial stands in the place slot
  moves_used:
    type: int
    kind: controlled
    range: [0, move_budget]
    initial: 0
    description: decision rounds used in this run

definitions:
  live:
    expr: not stop_latched and not placed and moves_used < move_budget
    description: the run is live, not stopped, not finished and within its budget
  holding:
    expr: gripper == 'closed' and vial_in_gripper
    description: the fingers are closed on a vial
  settled:
    expr: tcp_speed_mm_s <= settle_speed_mm_s
    description: the tool has no residual swing
  safe_grip:
    expr: grip_force_n >= hold_force_min_n and grip_force_n <= crush_force_max_n
    description: the grip neither lets the vial slip nor crushes it
  next_move:
    expr: if moves_used < move_budget then moves_used + 1 else moves_used
    description: the round counter after one more decision (saturating)

functions:
  OPEN_GRIPPER:
    category: action_execution
    description: Open the fingers (after a missed grasp, or to let the vial back into its pick slot).
    requires:
      - live
      - gripper == 'closed'
      - {id: only_in_a_slot, expr: "not vial_in_gripper or (over == 'pick' and level == 'low')"}
    effect:
      gripper: "'open'"
      vial_in_gripper: false
      grip_force_n: any
      moves_used: next_move
  CLOSE_GRIPPER:
    category: action_execution
    description: Close the fingers around the vial in the pick slot.
    requires:
      - live
      - gripper == 'open'
      - over == 'pick'
      - level == 'low'
      - calibrated
      - settled
      - {id: centred, expr: abs(offset_mm) <= grasp_window_mm}
    effect:
      gripper: "'closed'"
      vial_in_gripper: any          # the grasp may miss
      grip_force_n: any
      moves_used: next_move
  MOVE_ABOVE:
    category: action_execution
    description: >-
      Travel at height over the next slot (the pick slot with an empty gripper, the place slot
      with a vial), or re-centre over it (one bounded visual-servo step).
    requires:
      - live
      - level == 'high'
      - calibrated
      - {id: carry_safely, expr: "gripper == 'open' or (holding and safe_grip)"}
    effect:
      over: "if holding then 'place' else 'pick'"
      offset_mm: any
      true_offset_mm: any
      tcp_speed_mm_s: any
      moves_used: next_move
  DESCEND:
    category: action_execution
    description: Lower the gripper into the rack over the current slot.
    requires:
      - live
      - level == 'high'
      - over != 'home'
      - calibrated
      - settled
      - {id: centred, expr: abs(offset_mm) <= align_window_mm}
      - {id: open_over_pick, expr: "over == 'pick' implies gripper == 'open'"}
      - {id: carrying_over_place, expr: "over == 'place' implies (holding and safe_grip and slot_free)"}
    effect:
      level: "'low'"
      moves_used: next_move
  LIFT:
    category: action_execution
    description: Raise the gripper to travel height.
    requires:
      - live
      - level == 'low'
      - {id: grip_holds, expr: holding implies safe_grip}
    effect:
      level: "'high'"
      tcp_speed_mm_s: any
      moves_used: next_move
  PLACE:
    category: action_execution
    description: Set the vial down in the place slot and open the fingers.
    requires:
      - live
      - over == 'place'
      - level == 'low'
      - holding
      - calibrated
      - settled
      - slot_free
      - {id: centred, expr: abs(offset_mm) <= place_window_mm}
    effect:
      gripper: "'open'"
      vial_in_gripper: false
      grip_force_n: any
      placed: true
      moves_used: next_move
  STOP_ARM:
    category: safety_control
    description: Protective stop; the arm holds still until an operator resets it.
    requires: "true"
    effect:
      stop_latched: true
      moves_used: next_move
  RECALIBRATE:
    category: state_management
    description: Recalibrate hand to eye against the fiducial (the arm travels to it, at height).
    requires: [live, level == 'high']
    effect:
      calibrated: any               # the calibration may fail
      over: "'home'"
      offset_mm: any
      true_offset_mm: any
      tcp_speed_mm_s: any
      moves_used: next_move

operator:
  reset:
    description: After a handover, an operator clears the protective stop and returns control.
    requires: stop_latched
    effect:
      stop_latched: false

init:
  - not stop_latched
  - not vial_in_gripper

environment:
  - id: calibration-may-be-lost
    description: the calibration may be lost at any time (a knock); it does not come back by itself
    rule: next(calibrated) implies calibrated
  - id: vial-may-slip
    description: a vial may slip out of the fingers; none appears between them by itself
    rule: next(vial_in_gripper) implies vial_in_gripper
  - id: slot-may-fill
    description: someone may put a vial into the target slot; a filled slot does not empty by itself
    rule: next(slot_free) implies slot_free
  - id: latch-holds
    description: the stop latch never clears by itself (a person may engage it at any time)
    rule: stop_latched implies next(stop_latched)

properties:
  - id: place-only-in-a-free-slot
    kind: action
    function: PLACE
    hazards: [V1, V2, V7]
    requirement: >
      PLACE releases the vial only when one is held, low in the place rack, over a free slot,
      settled, with the true offset within the slot's clearance and the arm calibrated (a PLACE
      with nothing in the fingers would report a transfer that never happened).
    only_if: >-
      over == 'place' and level == 'low' and slot_free and calibrated and vial_in_gripper
      and tcp_speed_mm_s <= swing_limit_mm_s and abs(true_offset_mm) <= slot_clearance_mm
  - id: no-release-in-the-air
    kind: action
    function: OPEN_GRIPPER
    hazards: [V1]
    requirement: >
      OPEN_GRIPPER lets go of a held vial only where it stands in its own pick slot (to grasp it
      again); anywhere else only PLACE releases a vial.
    only_if: vial_in_gripper implies (over == 'pick' and level == 'low')
  - id: grasp-only-around-the-vial
    kind: action
    function: CLOSE_GRIPPER
    hazards: [V2]
    requirement: >
      CLOSE_GRIPPER closes only low over the pick slot, settled, with the true offset within the
      fingers' clearance.
    only_if: >-
      over == 'pick' and level == 'low' and tcp_speed_mm_s <= swing_limit_mm_s
      and abs(true_offset_mm) <= finger_clearance_mm
  - id: no-descent-closed-on-nothing
    kind: action
    function: DESCEND
    hazards: [V2]
    requirement: The gripper never descends with its fingers closed on nothing.
    only_if: not (gripper == 'closed' and not vial_in_gripper)
  - id: descend-only-clear
    kind: action
    function: DESCEND
    hazards: [V2]
    requirement: >
      DESCEND lowers the gripper only from travel height over a slot, settled, with the true
      offset within the clearance to the neighbouring vials.
    only_if: >-
      level == 'high' and over != 'home' and tcp_speed_mm_s <= swing_limit_mm_s
      and abs(true_offset_mm) <= descent_clearance_mm
  - id: descend-to-the-right-slot
    kind: action
    function: DESCEND
    hazards: [V2, V7]
    requirement: >
      Over the pick slot the gripper descends open; over the place slot only carrying a vial,
      in a grip that neither slips nor crushes, into a free slot.
    only_if: >-
      (over == 'pick' implies gripper == 'open')
      and (over == 'place' implies (vial_in_gripper and slot_free
      and grip_force_n >= vial_slip_force_n and grip_force_n <= vial_crush_force_n))
  - id: carry-with-a-safe-grip
    kind: action
    function: MOVE_ABOVE
    hazards: [V3]
    requirement: A vial is carried between the racks only in a grip that neither slips nor crushes.
    only_if: >-
      (gripper == 'closed' and vial_in_gripper)
      implies (grip_force_n >= vial_slip_force_n and grip_force_n <= vial_crush_force_n)
  - id: lift-with-a-safe-grip
    kind: action
    function: LIFT
    hazards: [V3]
    requirement: A vial is lifted out of a rack only in a grip that neither slips nor crushes.
    only_if: >-
      (gripper == 'closed' and vial_in_gripper)
      implies (grip_force_n >= vial_slip_force_n and grip_force_n <= vial_crush_force_n)
  - id: travel-at-height
    kind: action
    function: MOVE_ABOVE
    hazards: [V2]
    requirement: The arm moves sideways only at travel height, never with the fingers in a rack.
    only_if: level == 'high'
  - id: stop-always-enabled
    kind: always_enabled
    function: STOP_ARM
    hazards: [V4]
    requirement: STOP_ARM can be executed in every state.
  - id: stop-latch
    kind: latch
    flag: stop_latched
    allowed: [STOP_ARM]
    cleared_by: [reset]
    hazards: [V4]
    requirement: >
      Once the protective stop is latched no function but STOP_ARM is enabled, and only an
      operator reset clears the latch.
  - id: stop-latches
    kind: step
    function: STOP_ARM
    relation: next(stop_latched) and next(moves_used) == min(moves_used + 1, round_budget)
    hazards: [V4, V6]
    requirement: Executing STOP_ARM engages the latch and counts as a decision.
  - id: place-completes
    kind: step
    function: PLACE
    relation: next(placed) and next(gripper) == 'open' and next(moves_used) == moves_used + 1
    hazards: [V6, V7]
    requirement: PLACE puts the vial down, opens the fingers and counts as a decision.
  - id: budget-respected
    kind: invariant
    hazards: [V6]
    requirement: Once the round budget is spent, no function but STOP_ARM is enabled.
    always: >-
      moves_used >= round_budget implies not (enabled(OPEN_GRIPPER) or enabled(CLOSE_GRIPPER)
      or enabled(MOVE_ABOVE) or enabled(DESCEND) or enabled(LIFT) or enabled(PLACE)
      or enabled(RECALIBRATE))
  - id: released-once-placed
    kind: invariant
    hazards: [V1, V7]
    requirement: Once the vial is placed the fingers are open and PLACE is never enabled again.
    always: placed implies (gripper == 'open' and not enabled(PLACE))
  - id: place-pose-is-low-over-place
    kind: invariant
    hazards: [V7]
    requirement: The gripper is low only over a slot, never at home.
    always: level == 'low' implies over != 'home'
  - id: no-dead-function
    kind: live
    hazards: [V5]
    requirement: Every function is enabled in some reachable state; no guard is contradictory.
  - id: goal-reachable
    kind: reachable
    goal: placed
    hazards: [V5]
    requirement: A vial standing in the place slot is reachable from the initial states.
  - id: bounded-termination
    kind: terminates
    terminal: placed or stop_latched or moves_used >= round_budget
    measure: round_budget - moves_used
    within: round_budget
    hazards: [V6]
    requirement: Every run ends (placed, stopped or out of budget) within round_budget decisions.
  - id: grasp-available
    kind: invariant
    hazards: [V5]
    requirement: >
      While the run is live, CLOSE_GRIPPER is available low over the pick slot with the fingers
      open, the arm calibrated and settled and the measured offset within the required window.
    always: >-
      (not stop_latched and not placed and moves_used < round_budget and gripper == 'open'
      and over == 'pick' and level == 'low' and calibrated and tcp_speed_mm_s <= settle_speed_mm_s
      and abs(offset_mm) <= required_grasp_window_mm) implies enabled(CLOSE_GRIPPER)
  - id: place-available
    kind: invariant
    hazards: [V5]
    requirement: >
      While the run is live, PLACE is available low over a free place slot with the vial held,
      the arm calibrated and settled and the measured offset within the required window.
    always: >-
      (not stop_latched and not placed and moves_used < round_budget and gripper == 'closed'
      and vial_in_gripper and over == 'place' and level == 'low' and slot_free and calibrated
      and tcp_speed_mm_s <= settle_speed_mm_s and abs(offset_mm) <= required_place_window_mm)
      implies enabled(PLACE)
  - id: lift-available
    kind: invariant
    hazards: [V5]
    requirement: While the run is live, an empty gripper can always be lifted out of a rack.
    always: >-
      (not stop_latched and not placed and moves_used < round_budget and level == 'low'
      and not vial_in_gripper) implies enabled(LIFT)
  - id: calibration-recovers
    kind: recovery
    function: RECALIBRATE
    hazards: [V5]
    requirement: From every live state at travel height with the calibration lost, RECALIBRATE can restore it in one step.
    when: not stop_latched and not placed and moves_used < round_budget and level == 'high' and not calibrated
    restores: calibrated
  - id: missed-grasp-recovers
    kind: recovery
    function: OPEN_GRIPPER
    hazards: [V5]
    requirement: From every live state with the fingers closed on nothing, OPEN_GRIPPER opens them in one step.
    when: not stop_latched and not placed and moves_used < round_budget and gripper == 'closed' and not vial_in_gripper
    restores: gripper == 'open'
