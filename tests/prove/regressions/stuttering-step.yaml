# issue 21 item 1: k-induction's "all states distinct" constraint also covers the state after
# the violating step, so a step that leaves the state unchanged (WAIT, enabled only once the
# counter has moved, so the base case at k = 0 does not see it) is never considered.
# Both properties are false: STEP, then WAIT forever never reaches n >= 3, and WAIT does not
# grow n. The oracle's path: n = 0 --STEP--> n = 1 --WAIT--> n = 1.
schema_version: 2
id: stuttering-step-v1
version: 1.0.0
task: {halt: STEP, goal: STEP, instructions: [Go.]}
state:
  n: {type: int, kind: controlled, range: [0, 3], initial: 0}
functions:
  STEP: {category: action_execution, requires: n < 3, effect: {n: n + 1}}
  WAIT: {category: action_execution, requires: n >= 1}
properties:
  - {id: ends, kind: terminates, terminal: n >= 3, measure: 3 - n, within: 3}
  - {id: grows, kind: step, relation: next(n) > n}
