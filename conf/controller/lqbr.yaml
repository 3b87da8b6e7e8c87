# The exact linear-quadratic bounded-rational policy (soft Riccati). Needs a linear-quadratic problem.
_target_: torchbr.LQBR
