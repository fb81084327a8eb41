# Found by the differential campaign (issue 21 part 2), not one of the holes filed. No state is
# initial (init: false), so every property holds vacuously; wf:init-satisfiable is REFUTED.
# k-induction fails for `low` up to k = 3 (n is observed: the environment may move it to 3), Spacer
# answers unsat, and the prover records the interpretation of Inv at level -1
# (fp.get_cover_delta(-1, Inv) in prove/spacer.py), which here is `true`, not an inductive
# invariant: cvc5 answers sat on `low/main/property` (true does not imply n <= 2), so the
# certificate of a PROVED verdict carries an invariant that proves nothing. Fail-closed (the
# re-check fails and the gate refuses the certificate), but the recorded invariant is wrong.
schema_version: 2
id: no-initial-state-v1
version: 1.0.0
task: {halt: GO, goal: GO, instructions: [Go.]}
state:
  n: {type: int, range: [0, 3]}
functions:
  GO: {category: action_execution, requires: "true"}
init: ["false"]
properties:
  - {id: low, kind: invariant, always: n <= 2}
