# Ours, the dropout probe's memory-only control (docs/memory.md): the temporally blind control
# (blind.yaml) with the pick-and-play memory put back, so the memory is the only path between
# frames. Against blind.yaml it measures whether the memory alone can carry a dropped frame's
# answer from its neighbours.
model:
  memory:
    policy: ppm
  encoder:
    sst_temporal: false
  update:
    attention_time: false
    gru_kernel_t: 1
    head_kernel_t: 1
    upsample: convex2d
