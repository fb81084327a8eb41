"""End-to-end baselines: low-level policies that send continuous commands, and their shield.

The paper compares its function-level framework with the two dominant VLA paradigms; this
package builds both, small enough for a CPU, on the same MuJoCo plant (:mod:`medvla_sim.control`):

* :mod:`medvla_policy.e2e.openvla`: autoregressive action tokens (OpenVLA-style), each command
  component discretised into 256 bins, the bins as tokens of a tiny Qwen2.5-VL;
* :mod:`medvla_policy.e2e.pi0`: flow matching (π0-style), an action expert predicting a chunk of
  commands from a small encoder of both views and the proprioceptive state.

Both implement the kernel's :class:`~medvla_safety.runtime.shield.trials.LowLevelPolicy`
(``act(observation) -> command``). :mod:`medvla_safety.runtime.shield.map` maps each command to
the spec's functions so the same proved gate judges it before it reaches the plant;
:mod:`medvla_safety.runtime.shield.trials` runs the trials protocol.
Importing this package imports neither torch nor MuJoCo.
"""

from __future__ import annotations

__all__: list[str] = []
