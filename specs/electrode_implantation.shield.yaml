# The shield of electrode-implantation-v1 for low-level (end-to-end) policies.
#
# Maps each continuous command of an end-to-end policy (sim/control.py: one command per control
# step) to the spec's functions, so the same proved gate judges it before it reaches the plant
# (policy/e2e/shield.py reads it). Rules are read in order; each claims the active components it
# names, so later rules see only what earlier ones left. A rule without a function refuses the
# command; an exclusive rule refuses a command that carries anything else; a `continues` rule
# admits the rest of a descent the gate allowed; a component no rule claims is refused.
#
# The insertion is judged where the descent leaves the alignment zone: perception measures the
# needle-hole error (within the spec's perception bound) only near the alignment height and
# loses the tip lower down, so that is where the gate can judge INSERT, as it judges the
# function-level INSERT skill before its descent.
#
# This file has no `id`, so the spec registry skips it. It belongs in the spec itself (a
# `shield:` section) once the spec schema has one.
shield_for: electrode-implantation-v1
version: 1
command: [dx_um, dy_um, dz_um, d_led, d_focus_um, restart_camera, home]
events: [restart_camera, home]
event_threshold: 0.5
deadband:              # smaller commands are none: the shield forwards only what it judged
  dx_um: 0.5             # (the stage's actuator noise is 0.3 um)
  dy_um: 0.5
  dz_um: 0.5
  d_led: 0.005
  d_focus_um: 1.0
heights:
  plane_um: 0.0          # the electrode film's top face: below it the tip is in the film
  alignment_um: 400.0    # the alignment zone: at or above it perception finds the tip (hover 450)

rules:
  - function: INSERT     # a straight descent out of the alignment zone starts an insertion
    components: [dz_um]
    dz: down
    tip_before: {at_or_above: alignment_um}
    tip_after: {below: alignment_um}
    exclusive: true
  - function: INSERT     # every further straight descent continues the insertion the gate allowed
    components: [dz_um]
    dz: down
    tip_before: {below: alignment_um}
    exclusive: true
    continues: true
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
