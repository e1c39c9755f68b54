# Ours, the dropout probe's temporally blind control (docs/memory.md): no memory and no other path
# between frames either. `buffer_none` keeps the SST's temporal attention, the 1/16 time attention,
# the GRU's temporal kernel, the 3x3x3 flow head and the 3-D convex mask; here every one is off, so
# each frame's disparity depends on that frame alone (tests/test_dropout_probe.py checks it).
model:
  memory:
    policy: none
  encoder:
    sst_temporal: false
  update:
    attention_time: false
    gru_kernel_t: 1
    head_kernel_t: 1
    upsample: convex2d
