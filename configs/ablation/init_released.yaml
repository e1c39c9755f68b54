# Ours vs released initialisation of the read-out: PPM with PyTorch's default conv init
# for to_qk and to_v, as in the release (the tiny preset ties q/k at 10x and sets v = F_cost).
model:
  memory:
    qk_init: default
    qk_init_gain: 1.0
    v_init: default
