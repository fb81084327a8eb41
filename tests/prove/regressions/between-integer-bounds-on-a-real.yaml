# Found by the differential campaign (issue 21 part 2), not one of the holes filed: an effect
# {between: [0, 1]} on a real variable, written with integer numerals. Z3 proves every check
# and the oracle agrees, but cvc5 cannot re-check wf:effects-in-domain: the certifier writes
# (ite (>= 0 0.0) 0 0.0), whose branches are Int and Real, and cvc5 rejects the script, so
# `certify` fails on a correct proof.
schema_version: 2
id: between-integer-bounds-v1
version: 1.0.0
task: {halt: GO, goal: GO, instructions: [Go.]}
state:
  r: {type: real, range: [0, 1]}
functions:
  GO: {category: action_execution, requires: "true", effect: {r: {between: [0, 1]}}}
properties:
  - {id: live, kind: live}
