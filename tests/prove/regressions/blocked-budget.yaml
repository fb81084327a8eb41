# issue 21 item 8: USE spends a budget that runs out: at b = 0 its effect gives b = -1, outside
# the domain, so USE is enabled and has no next state. wf:steps-complete is PROVED (Z3's qe2
# turns the step's existential into true); cvc5 answers sat; the oracle's path is
# b = 2 --USE--> b = 1 --USE--> b = 0, where USE is blocked.
schema_version: 2
id: blocked-budget-v1
version: 1.0.0
task: {halt: USE, goal: USE, instructions: [Go.]}
state:
  b: {type: int, kind: controlled, range: [0, 2], initial: 2}
functions:
  USE: {category: action_execution, requires: "true", effect: {b: b - 1}}
properties:
  - {id: live, kind: live}
