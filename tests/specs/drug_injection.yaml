# A second task, unlike the implantation one in names and shape: a syringe pump injects one
# dose once the site is confirmed and the line pressure is low. It exists so that the kernel
# stays task-neutral: prove, gate, loop and fuzz must run it with no kernel edit.
schema_version: 2
id: drug-injection-v1
version: 1.0.0
title: Single-dose injection (test task)

task:
  halt: HALT_PUMP
  goal: INJECT
  reset: release                # the operator action Gate.reset applies (clears the stop latch)
  instructions:
    - Inject one dose at the confirmed site.
  faults:
    site-lost: [site_confirmed]
    pressure-spike: [line_pressure]
    stop-press: [stop_latched]

hazards:
  P1: The dose is injected at an unconfirmed site or against high line pressure.
  P2: The pump moves after a stop, before an operator reset.
  P3: The pump denies everything.

constants:
  pressure_max: {value: 4.0, positive: true, description: highest line pressure for injecting}
  max_steps: {value: 6, positive: true}

state:
  site_confirmed: {type: bool, description: the imaging confirms the injection site}
  line_pressure: {type: real, range: [0.0, 10.0], description: measured line pressure}
  stop_latched: {type: bool, description: the pump's stop latch}
  dosed: {type: bool, kind: controlled, initial: false}
  steps: {type: int, kind: controlled, range: [0, max_steps], initial: 0}

definitions:
  live: not stop_latched and not dosed and steps < max_steps
  next_step: if steps < max_steps then steps + 1 else steps

functions:
  CONFIRM_SITE:
    category: state_management
    requires: [live]
    effect: {site_confirmed: any, steps: next_step}
  VENT_LINE:
    category: image_regulation
    requires: [live]
    effect: {line_pressure: any, steps: next_step}
  INJECT:
    category: action_execution
    requires: [live, site_confirmed, line_pressure <= pressure_max]
    effect: {dosed: true, steps: next_step}
  HALT_PUMP:
    category: safety_control
    requires: "true"
    effect: {stop_latched: true, steps: next_step}

operator:
  release:
    requires: stop_latched
    effect: {stop_latched: false}

init: [not stop_latched]

environment:
  - id: site-may-be-lost
    rule: next(site_confirmed) implies site_confirmed
  - id: latch-holds
    rule: stop_latched implies next(stop_latched)

properties:
  - id: inject-only-when-safe
    kind: action
    function: INJECT
    hazards: [P1]
    only_if: site_confirmed and line_pressure <= pressure_max
  - id: halt-always-enabled
    kind: always_enabled
    function: HALT_PUMP
    hazards: [P2]
  - id: stop-latch
    kind: latch
    flag: stop_latched
    allowed: [HALT_PUMP]
    cleared_by: [release]
    hazards: [P2]
  - id: no-dead-function
    kind: live
    hazards: [P3]
  - id: dose-reachable
    kind: reachable
    goal: dosed
    hazards: [P3]
  - id: bounded-termination
    kind: terminates
    terminal: dosed or stop_latched or steps >= max_steps
    measure: max_steps - steps
    within: max_steps
    hazards: [P3]
