# Ours (not in the paper's tables): PPM with the read-out gate open at the start, alpha_init 0.1
# instead of the release's 0 (docs/memory.md, the dropout probe). Same equation, same weights
# otherwise; at alpha = 0 the read-out's q, k, v and PE get no gradient until alpha moves.
model:
  memory:
    policy: ppm
    alpha_init: 0.1
