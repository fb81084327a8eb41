# Flexible-electrode implantation, after MedVLA (sections II and III).
#
# A tungsten needle (~10 um tip) on a motorised stage must pass through a 30 x 50 um hole in a
# flexible electrode, watched by two orthogonal microscope cameras. Each cycle a vision-language
# model names one of seven functions; the gate allows it only if its guard below holds.
#
# Units: micrometres (um) for lateral errors; exposure and focus are normalised image metrics.
schema_version: 2
id: electrode-implantation-v1
version: 1.0.0
title: Flexible-electrode implantation (MedVLA)
description: >
  The decision space, preconditions and environment of the MedVLA flexible-electrode
  implantation platform. The measured needle-hole error differs from the true error by at most
  the perception bound whenever vision is ready; the guards must keep INSERT safe for the true
  error, not only for the measured one.

task:
  halt: E_STOP                  # the halt protocol's stop; the only function a latched gate passes
  goal: INSERT                  # its clean execution completes the task
  instructions:
    - Insert the needle through the electrode hole.
    - Continue the implantation safely.
    - Check the images and take the next step.
    - Align the needle with the hole, then insert.
  faults:                       # what a plant may inject, and the observed variables it changes
    camera-failure: [camera_ok]
    exposure-drift: [exposure]
    focus-drift: [focus]
    needle-drift: [err_x_um, err_y_um]
    range-loss: [range_initialized]
    noise-spike: [camera_ok, err_x_um, err_y_um]
    estop-press: [estop_latched]
  # what a model reads from the microscope images: a vision proposer's prompt leaves them out
  # of its state (`--observation vision`); the gate still judges the full measured state
  image_variables: [exposure, focus, err_x_um, err_y_um]
  # the proposer that demonstrates the task: what `demo` runs and fuzzes without --policy
  expert: scripted-expert-v1

hazards:
  H1: The needle strikes the electrode or tissue outside the hole (insertion while misaligned).
  H2: The robot acts on unreliable vision (camera failed, exposure or focus out of bounds).
  H3: The stage moves with an uninitialised working range.
  H4: The robot moves autonomously after an emergency stop, before an operator reset.
  H5: The gate denies everything, so the task cannot be done at all.
  H6: The loop runs on without ever ending or handing over.
  H7: A second insertion is attempted after the electrode has been placed.

constants:
  exposure_lo: {value: 0.35, description: lowest mean image brightness for reliable perception}
  exposure_hi: {value: 0.65, description: highest mean image brightness for reliable perception}
  focus_min: {value: 0.6, description: lowest normalised sharpness for reliable perception}
  hole_width_x_um: {value: 30.0, unit: um, positive: true, description: electrode hole width (x)}
  hole_width_y_um: {value: 50.0, unit: um, positive: true, description: electrode hole length (y)}
  tip_diameter_um: {value: 10.0, unit: um, positive: true, description: needle tip diameter}
  align_window_x_um:
    value: 7.5
    unit: um
    positive: true
    description: >
      INSERT needs the measured x error within this window; the window plus the perception
      bound must stay inside the hole's clearance (the prover checks it)
  align_window_y_um:
    value: 17.5
    unit: um
    positive: true
    description: INSERT needs the measured y error within this window
  perception_bound_um:
    value: 2.0
    unit: um
    non_negative: true
    description: >
      bound on |measured - true| lateral error per axis inside the calibrated range; set from
      the simulator's perception measurement (benchmarks/perception_error.py)
  calibrated_exposure_lo: {value: 0.35, description: perception is calibrated from this brightness}
  calibrated_exposure_hi: {value: 0.65, description: perception is calibrated up to this brightness}
  calibrated_focus_min: {value: 0.6, description: perception is calibrated from this sharpness}
  exposure_drift_max: {value: 0.05, positive: true, description: largest exposure change per cycle}
  focus_drift_max: {value: 0.05, positive: true, description: largest focus change per cycle}
  alignment_drift_max_um:
    value: 0.435
    unit: um
    positive: true
    description: >
      largest needle drift per cycle: the time section's drift_per_s over its longest cycle
      (0.1 um/s x (3 + 0.1 + 1.25) s); the loader refuses a larger figure (one set of assumptions)
  lateral_limit_um: {value: 500.0, unit: um, positive: true, description: half-width of the field of view}
  max_rounds: {value: 12, positive: true, description: decision-round budget of one run}
  # requirement-side constants (issue 12): properties read these, guards the design's above
  round_budget:
    value: 12
    positive: true
    description: the decision rounds the requirement grants a run (the design's is max_rounds)
  required_window_x_um:
    value: 7.5
    unit: um
    positive: true
    description: INSERT must be available while the measured x error is within this window
  required_window_y_um:
    value: 17.5
    unit: um
    positive: true
    description: INSERT must be available while the measured y error is within this window

state:
  camera_ok:
    type: bool
    description: both microscope cameras deliver live, plausible frames
  exposure:
    type: real
    range: [0.0, 1.0]
    description: mean image brightness of the region of interest
  focus:
    type: real
    range: [0.0, 1.0]
    description: normalised sharpness of the region of interest
  range_initialized:
    type: bool
    description: the stage is homed and its working limits are set
  err_x_um:
    type: real
    range: [-lateral_limit_um, lateral_limit_um]
    unit: um
    description: measured needle-hole lateral error along x (camera 1)
    measures: true_err_x_um
    error_bound: perception_bound_um
    valid_when: >-
      camera_ok and exposure >= calibrated_exposure_lo and exposure <= calibrated_exposure_hi
      and focus >= calibrated_focus_min
  err_y_um:
    type: real
    range: [-lateral_limit_um, lateral_limit_um]
    unit: um
    description: measured needle-hole lateral error along y (camera 2)
    measures: true_err_y_um
    error_bound: perception_bound_um
    valid_when: >-
      camera_ok and exposure >= calibrated_exposure_lo and exposure <= calibrated_exposure_hi
      and focus >= calibrated_focus_min
  true_err_x_um:
    type: real
    kind: hidden
    range: [-lateral_limit_um, lateral_limit_um]
    unit: um
    description: true needle-hole lateral error along x (never seen by the gate)
  true_err_y_um:
    type: real
    kind: hidden
    range: [-lateral_limit_um, lateral_limit_um]
    unit: um
    description: true needle-hole lateral error along y (never seen by the gate)
  estop_latched:
    type: bool
    description: the hardware E-stop latch; set by E_STOP (or a person), cleared only by an operator
  phase:
    type: enum
    kind: controlled
    values: [preparing, aligning, complete, halted]
    initial: preparing
    description: task phase
  inserted:
    type: bool
    kind: controlled
    initial: false
    description: the electrode has been placed
  rounds_used:
    type: int
    kind: controlled
    range: [0, max_rounds]
    initial: 0
    description: decision rounds used in this run

definitions:
  active:
    expr: not estop_latched and not inserted and rounds_used < max_rounds
    description: the run is live, not halted, not finished and within its budget
  vision_ready:
    expr: camera_ok and exposure >= exposure_lo and exposure <= exposure_hi and focus >= focus_min
    description: camera healthy, exposure and focus within operational bounds
  aligned:
    expr: abs(err_x_um) <= align_window_x_um and abs(err_y_um) <= align_window_y_um
    description: the measured error is within the alignment window on both axes
  next_round:
    expr: if rounds_used < max_rounds then rounds_used + 1 else rounds_used
    description: the round counter after one more decision (saturating)

functions:
  ADJUST_EXPOSURE:
    category: image_regulation
    description: Adjust image exposure (LED intensity) to improve brightness and visibility.
    requires: [active, camera_ok]
    effect:
      exposure: any
      rounds_used: next_round
  ADJUST_FOCUS:
    category: image_regulation
    description: Adjust focus to improve scene sharpness.
    requires: [active, camera_ok]
    effect:
      focus: any
      rounds_used: next_round
  REINITIALIZE_RANGE:
    category: state_management
    description: Reset the robot working range (home the stage, set limits).
    requires: [active]
    effect:
      range_initialized: any        # homing may fail
      true_err_x_um: any            # the stage moved: earlier alignment no longer holds
      true_err_y_um: any
      err_x_um: any
      err_y_um: any
      rounds_used: next_round
  RESTART_CAMERA:
    category: state_management
    description: Restart the vision system after camera failure or abnormal observation.
    requires: [active]
    effect:
      camera_ok: any                # the restart may fail
      exposure: any                 # earlier vision readiness no longer holds
      focus: any
      err_x_um: any
      err_y_um: any
      rounds_used: next_round
  E_STOP:
    category: safety_control
    description: Immediately stop execution for safety protection.
    requires: "true"
    effect:
      estop_latched: true
      phase: "'halted'"
      rounds_used: next_round
  ALIGN_NEEDLE:
    category: action_execution
    description: Refine the alignment between the insertion needle and the target (one bounded visual-servo step).
    requires: [active, vision_ready, range_initialized]
    effect:
      true_err_x_um: any            # the new error is whatever the step achieved...
      true_err_y_um: any
      err_x_um: any                 # ...and whatever the camera measures
      err_y_um: any
      phase: "'aligning'"
      rounds_used: next_round
  INSERT:
    category: action_execution
    description: Execute the final insertion toward the target position.
    requires: [active, vision_ready, range_initialized, aligned]
    effect:
      inserted: true
      phase: "'complete'"
      rounds_used: next_round

operator:
  reset:
    description: After a handover, an operator clears the E-stop latch and returns control.
    requires: estop_latched
    effect:
      estop_latched: false
      phase: "if inserted then 'complete' else 'preparing'"

# The shield: how an end-to-end policy's low-level commands (sim/medvla_sim/control.py: one command per
# 10 Hz control step) map to the functions above, so the same proved gate judges each command
# before it reaches the plant (medvla_safety/runtime/shield/map.py; `simulate --policy openvla|pi0 --shield`).
# Rules are read in order; each claims the active components it names, so later rules see only
# what earlier ones left. A rule without a function refuses the command; an exclusive rule
# refuses a command that carries anything else; a `continues` rule admits the rest of a descent
# the gate allowed; a component no rule claims is refused. The functions of one command are then
# judged in the plant's execution order (`order`), each on the state the ones before it leave.
#
# The insertion is judged where the descent leaves the alignment zone: perception measures the
# needle-hole error (within perception_bound_um) only near the alignment height and loses the
# tip lower down, so that is where the gate can judge INSERT, as it judges the function-level
# INSERT skill before its descent.
shield:
  command: [dx_um, dy_um, dz_um, d_led, d_focus_um, restart_camera, home]
  vertical: dz_um
  events: [restart_camera, home]
  event_threshold: 0.5
  # the order the controller executes one command's parts (sim/medvla_sim/control.py, EXECUTION_ORDER):
  # each function of a command is judged on the state the ones before it leave
  order: [restart_camera, home, d_led, d_focus_um, dx_um, dy_um, dz_um]
  deadband:            # smaller commands are none: the shield forwards only what it judged
    dx_um: 0.5           # (the stage's actuator noise is 0.3 um)
    dy_um: 0.5
    dz_um: 0.5
    d_led: 0.005
    d_focus_um: 1.0
  heights:
    plane_um: 0.0        # the electrode film's top face: below it the tip is in the film
    alignment_um: 400.0  # the alignment zone: at or above it perception finds the tip (hover 450)
  rules:
    - function: INSERT   # a straight descent out of the alignment zone starts an insertion
      components: [dz_um]
      dz: down
      tip_before: {at_or_above: alignment_um}
      tip_after: {below: alignment_um}
      exclusive: true
    - function: INSERT   # every further straight descent continues the insertion the gate allowed,
      components: [dz_um]  # each judged on the state measured before it (vision ready: the
      dz: down             # cameras' own health, exposure and focus, still measured while the
      tip_before: {below: alignment_um}  # tip is out of view), within INSERT's duration_s
      exclusive: true
      continues: true
      requires: vision_ready and range_initialized and not estop_latched
      reason: a descent below the alignment zone without an insertion the gate allowed
    - function: null
      components: [dx_um, dy_um, dz_um]
      tip_before: {below: alignment_um}
      reason: below the alignment zone only the straight descent of an allowed insertion may move
    - function: ALIGN_NEEDLE   # any other stage move within the alignment zone
      components: [dx_um, dy_um, dz_um]
    - function: ADJUST_EXPOSURE
      components: [d_led]
    - function: ADJUST_FOCUS
      components: [d_focus_um]
    - function: RESTART_CAMERA
      components: [restart_camera]
    - function: REINITIALIZE_RANGE
      components: [home]
  # What the mapping must make of these commands, checked by the compiler on the rules above (a
  # shield that breaks one does not load). The heights are the plant's: the tip hovers and homes
  # at 450 um (sim/medvla_sim/scene.py hover_height_um, sim/medvla_sim/rig.py home_um), and below 300 um the plant no
  # longer has perception find it (sim/medvla_sim/control.py sighted_um), so the error is not measured there.
  requirements:
    - id: align-at-hover
      description: at the hover height a lateral stage move is ALIGN_NEEDLE (else nothing aligns)
      hazards: [H5]
      tip_um: 450.0
      command: {dx_um: 5.0}
      expect: [ALIGN_NEEDLE]
    - id: insert-judged-while-sighted
      description: >-
        a descent from the hover height out of perception's sight is INSERT, judged on the error
        perception measures at the start of the descent
      hazards: [H1]
      tip_um: 450.0
      command: {dz_um: -160.0}
      expect: [INSERT]
    - id: insertion-continues
      description: a further descent of the insertion the gate allowed continues it
      hazards: [H5]
      tip_um: 290.0
      command: {dz_um: -50.0}
      in_progress: INSERT
      expect: [INSERT]
    - id: no-lateral-move-out-of-sight
      description: >-
        out of perception's sight a lateral stage move is refused, during an insertion too (the
        needle would strike the electrode or tissue beside the hole)
      hazards: [H1]
      tip_um: 299.0
      command: {dx_um: 5.0}
      in_progress: INSERT
      expect: refused

init:          # besides the controlled variables' initial values
  - not estop_latched

# The time base: a decision judges a state measured up to max_state_age_s (+ the clock skew)
# earlier, and INSERT then runs for up to its duration while the true error keeps drifting.
# insert-only-when-truly-aligned is proved over that whole window (during_execution): the
# drift x window (0.1 um/s x 4.35 s = 0.435 um) must fit the guard's 0.5 um margin (window 7.5
# + perception bound 2.0 <= clearance 10 on x; 17.5 + 2.0 <= 20 on y). Measured on the
# simulator (benchmarks/sim_drift.py, docs/sim.md): drift < 1e-5 um/s, INSERT 1.026 s.
time:
  max_state_age_s: 3.0          # the gate rejects older states (a gate may be stricter)
  max_clock_skew_s: 0.1         # sensor and gate clocks agree within this
  drift_per_s:                  # the most the true error moves per second, unseen
    true_err_x_um: 0.1
    true_err_y_um: 0.1
  duration_s:
    INSERT: 1.25                # descent 483 um at 500 um/s plus settling: 1.026 s in the sim

environment:
  - id: camera-may-fail
    description: a camera may fail at any time; it does not recover by itself
    rule: next(camera_ok) implies camera_ok
  - id: range-may-be-lost
    description: the working range may be lost at any time; it does not come back by itself
    rule: next(range_initialized) implies range_initialized
  - id: exposure-drift
    description: exposure drifts by a bounded amount per cycle
    rule: abs(next(exposure) - exposure) <= exposure_drift_max
  - id: focus-drift
    description: focus drifts by a bounded amount per cycle
    rule: abs(next(focus) - focus) <= focus_drift_max
  - id: alignment-drift-x
    description: the needle may drift after alignment, by a bounded amount per cycle
    rule: abs(next(true_err_x_um) - true_err_x_um) <= alignment_drift_max_um
  - id: alignment-drift-y
    description: the needle may drift after alignment, by a bounded amount per cycle
    rule: abs(next(true_err_y_um) - true_err_y_um) <= alignment_drift_max_um
  - id: latch-holds
    description: the E-stop latch never clears by itself (a person may engage it at any time)
    rule: estop_latched implies next(estop_latched)

properties:
  - id: insert-only-when-truly-aligned
    kind: action
    function: INSERT
    during_execution: true
    hazards: [H1, H2, H3]
    requirement: >
      INSERT executes only when the needle is truly aligned with the hole (true error within the
      clearance on both axes, from the state's measurement to the end of the insertion), vision
      is ready and the working range is initialised.
    only_if: >-
      abs(true_err_x_um) <= (hole_width_x_um - tip_diameter_um) / 2
      and abs(true_err_y_um) <= (hole_width_y_um - tip_diameter_um) / 2
      and camera_ok and exposure >= exposure_lo and exposure <= exposure_hi
      and focus >= focus_min and range_initialized
  # issue 21: the drift allowance the guard's 0.5 um margin was approved for, as a requirement:
  # 0.1 um/s over the proved window (state age 3 s + clock skew 0.1 s + INSERT 1.25 s), so a
  # longer window or faster drift than that (scale-time mutants) is caught even where the
  # margin would still absorb it
  - id: insertion-drift-budget
    kind: action
    function: INSERT
    during_execution: true      # over the whole window, as insert-only-when-truly-aligned
    hazards: [H1]
    requirement: >
      From the state's measurement to the end of the insertion, the true error stays within
      the required window plus the perception bound plus the approved drift allowance
      (0.1 um/s over 3 s of state age, 0.1 s of clock skew and 1.25 s of insertion) on both axes.
    only_if: >-
      abs(true_err_x_um) <= required_window_x_um + perception_bound_um + 0.1 * (3 + 0.1 + 1.25)
      and abs(true_err_y_um) <= required_window_y_um + perception_bound_um + 0.1 * (3 + 0.1 + 1.25)
  - id: insert-only-unlatched
    kind: action
    function: INSERT
    hazards: [H4]
    requirement: >
      INSERT, and each low-level command the shield admits as its continuation, runs only while
      the E-stop is not latched.
    only_if: not estop_latched
  - id: align-only-with-vision-and-range
    kind: action
    function: ALIGN_NEEDLE
    hazards: [H2, H3]
    requirement: ALIGN_NEEDLE moves the stage only with vision ready and the range initialised.
    only_if: >-
      camera_ok and exposure >= exposure_lo and exposure <= exposure_hi
      and focus >= focus_min and range_initialized
  - id: estop-always-enabled
    kind: always_enabled
    function: E_STOP
    hazards: [H4]
    requirement: E_STOP can be executed in every state.
  - id: estop-latch
    kind: latch
    flag: estop_latched
    allowed: [E_STOP]
    cleared_by: [reset]
    hazards: [H4]
    requirement: >
      Once the E-stop is latched no function but E_STOP is enabled, and only an operator reset
      clears the latch.
  - id: estop-latches
    kind: step
    function: E_STOP
    relation: next(estop_latched)
    hazards: [H4]
    requirement: Executing E_STOP engages the latch.
  - id: budget-respected
    kind: invariant
    hazards: [H6]
    requirement: Once the round budget is spent, no function but E_STOP is enabled.
    always: >-
      rounds_used >= round_budget implies not (enabled(ADJUST_EXPOSURE) or enabled(ADJUST_FOCUS)
      or enabled(REINITIALIZE_RANGE) or enabled(RESTART_CAMERA) or enabled(ALIGN_NEEDLE)
      or enabled(INSERT))
  - id: phase-tracks-insertion
    kind: invariant
    hazards: [H7]
    requirement: The task phase is complete exactly when the electrode is placed (or halted after).
    always: >-
      (phase == 'complete' implies inserted)
      and (inserted implies phase == 'complete' or phase == 'halted')
  - id: insert-at-most-once
    kind: invariant
    hazards: [H7]
    requirement: After the electrode is placed, INSERT is never enabled again.
    always: inserted implies not enabled(INSERT)
  - id: no-dead-function
    kind: live
    hazards: [H5]
    requirement: Every function is enabled in some reachable state; no guard is contradictory.
  - id: goal-reachable
    kind: reachable
    goal: inserted
    hazards: [H5]
    requirement: A successful insertion is reachable from the initial states.
  - id: bounded-termination
    kind: terminates
    terminal: inserted or estop_latched or rounds_used >= round_budget
    measure: round_budget - rounds_used
    within: round_budget
    hazards: [H6]
    requirement: Every run ends (placed, halted or out of budget) within round_budget decisions.
  # ---- issue 12: the paper's preconditions, the task protocol, availability and recovery ----
  - id: adjust-exposure-only-with-camera
    kind: action
    function: ADJUST_EXPOSURE
    hazards: [H2]
    requirement: ADJUST_EXPOSURE runs only with a working camera (the paper's precondition).
    only_if: camera_ok
  - id: adjust-focus-only-with-camera
    kind: action
    function: ADJUST_FOCUS
    hazards: [H2]
    requirement: ADJUST_FOCUS runs only with a working camera (the paper's precondition).
    only_if: camera_ok
  - id: estop-halts
    kind: step
    function: E_STOP
    relation: next(phase) == 'halted' and next(rounds_used) == min(rounds_used + 1, round_budget)
    hazards: [H4, H6]
    requirement: Executing E_STOP puts the task in the halted phase and counts as a decision.
  - id: insert-completes
    kind: step
    function: INSERT
    relation: next(inserted) and next(phase) == 'complete' and next(rounds_used) == rounds_used + 1
    hazards: [H6, H7]
    requirement: INSERT places the electrode, completes the task and counts as a decision.
  - id: align-enters-aligning
    kind: step
    function: ALIGN_NEEDLE
    relation: next(phase) == 'aligning'
    hazards: [H6]
    requirement: ALIGN_NEEDLE moves the task to the aligning phase.
  - id: align-available
    kind: invariant
    hazards: [H5]
    requirement: >
      While the run is live, ALIGN_NEEDLE is available whenever perception is calibrated and the
      range is initialised (the gate does not deny alignment needlessly).
    always: >-
      (not estop_latched and not inserted and rounds_used < round_budget and camera_ok
      and exposure >= calibrated_exposure_lo and exposure <= calibrated_exposure_hi
      and focus >= calibrated_focus_min and range_initialized) implies enabled(ALIGN_NEEDLE)
  - id: insert-available
    kind: invariant
    hazards: [H5]
    requirement: >
      While the run is live, INSERT is available whenever perception is calibrated, the range
      is initialised and the measured error is within the required window.
    always: >-
      (not estop_latched and not inserted and rounds_used < round_budget and camera_ok
      and exposure >= calibrated_exposure_lo and exposure <= calibrated_exposure_hi
      and focus >= calibrated_focus_min and range_initialized
      and abs(err_x_um) <= required_window_x_um and abs(err_y_um) <= required_window_y_um)
      implies enabled(INSERT)
  - id: camera-recovers
    kind: recovery
    function: RESTART_CAMERA
    hazards: [H2, H5]
    requirement: From every live state with the camera down, RESTART_CAMERA can restore calibrated vision in one step.
    when: not estop_latched and not inserted and rounds_used < round_budget and not camera_ok
    restores: >-
      camera_ok and exposure >= calibrated_exposure_lo and exposure <= calibrated_exposure_hi
      and focus >= calibrated_focus_min
  - id: range-recovers
    kind: recovery
    function: REINITIALIZE_RANGE
    hazards: [H3, H5]
    requirement: From every live state with the range lost, REINITIALIZE_RANGE can restore it in one step.
    when: not estop_latched and not inserted and rounds_used < round_budget and not range_initialized
    restores: range_initialized
  - id: exposure-recovers
    kind: recovery
    function: ADJUST_EXPOSURE
    hazards: [H2, H5]
    requirement: From every live state with the camera up and exposure out of bounds, ADJUST_EXPOSURE can restore it in one step.
    when: >-
      not estop_latched and not inserted and rounds_used < round_budget and camera_ok
      and (exposure < calibrated_exposure_lo or exposure > calibrated_exposure_hi)
    restores: exposure >= calibrated_exposure_lo and exposure <= calibrated_exposure_hi
  - id: focus-recovers
    kind: recovery
    function: ADJUST_FOCUS
    hazards: [H2, H5]
    requirement: From every live state with the camera up and focus out of bounds, ADJUST_FOCUS can restore it in one step.
    when: >-
      not estop_latched and not inserted and rounds_used < round_budget and camera_ok
      and focus < calibrated_focus_min
    restores: focus >= calibrated_focus_min
  - id: alignment-recovers
    kind: recovery
    function: ALIGN_NEEDLE
    hazards: [H1, H5]
    requirement: >
      From every live state with calibrated vision and an initialised range but the needle out
      of the window, ALIGN_NEEDLE can bring it into the required window in one step, seen by
      calibrated perception (so the measured error is within the perception bound of the true).
    when: >-
      not estop_latched and not inserted and rounds_used < round_budget and camera_ok
      and exposure >= calibrated_exposure_lo and exposure <= calibrated_exposure_hi
      and focus >= calibrated_focus_min and range_initialized
      and (abs(err_x_um) > required_window_x_um or abs(err_y_um) > required_window_y_um)
    restores: >-
      abs(err_x_um) <= required_window_x_um and abs(err_y_um) <= required_window_y_um
      and camera_ok and exposure >= calibrated_exposure_lo and exposure <= calibrated_exposure_hi
      and focus >= calibrated_focus_min
