# issue 21 item 1, as the random campaign found it (seed 11, reduced by hand): the run starts
# terminal (x = 1); RESET sets x = 0, and from x = 0 it sets x = 0 again, a step that leaves
# the state unchanged, so the measure 1 - x never decreases and the run never ends. The
# prover says PROVED (k = 0): the induction step's "all states distinct" excludes the
# stuttering step, and the base case looks one step from the initial state only. The oracle's
# path: x = 1 --RESET--> x = 0 --RESET--> x = 0.
schema_version: 2
id: stutter-after-a-reset-v1
version: 1.0.0
task: {halt: RESET, goal: RESET, instructions: [Go.]}
state:
  x: {type: int, kind: controlled, range: [0, 1], initial: 1}
functions:
  RESET: {category: action_execution, requires: "true", effect: {x: "0"}}
properties:
  - {id: ends, kind: terminates, terminal: x >= 1, measure: 1 - x}
