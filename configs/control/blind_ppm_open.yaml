# Ours, the dropout probe's memory-only control with the read-out gate open at the start
# (docs/memory.md): blind_ppm.yaml with alpha_init 0.1. At alpha = 0 (the release's init) the
# read-out's q, k, v and PE get no gradient until alpha moves; here they train from step 0.
base: [blind_ppm.yaml]
model:
  memory:
    alpha_init: 0.1
