# A small PPMStereo that trains on a 2-core CPU in minutes (64x128 clips of a few frames): the same
# modules as the paper preset at smaller widths and kernels, with a trainable CNN as the extra
# context encoder (ConvNeXt is for the released sizes), and the sign-keeping hand-off between scales.
base: [ppmstereo.yaml]
model:
  hidden_dim: 32
  context_dim: 32
  # 1 at 1/16, 1 at 1/8, 3 at 1/4, in training and at test. Chosen by 1-thread runs of the embedded
  # default (docs/results.md), validation EPE / δ3px on the 8 val clips: 4 iterations (900 steps,
  # K = 5) scored 1.267 / 9.28 at N = 4 and 1.351 / 9.66 at N = 8; 3 iterations (870 steps, K = 5)
  # 1.269 / 8.90 at N = 3 at two thirds of the step time; 2 iterations (1160 steps, K = 3) 1.432 /
  # 9.38. Testing with more iterations than trained hurt each of them (3 -> 6: 1.296 -> 1.528).
  train_iters: 3
  test_iters: 3
  # Trained from scratch, so the finer stage starts at the coarse estimate (model.py): with the
  # release's sign flip a 100-step run reached a validation EPE (8 clips, N = 8) of 4.09 px, 2.71 without.
  handoff: consistent
  encoder:
    feature_dim: 64
    stem_channels: 24
    stage_channels: [24, 32, 64]
    sst_depth: 1
    sst_heads: 4
  context:
    kind: cnn
    base_channels: 16
  corr:
    pool: ceil             # ours: an odd level width keeps its last column, so any W >= 32 works (the
                           # released floor needs W >= 128); identical to floor at widths that are
                           # multiples of 128, e.g. the 64x128 synthetic clips it trains on
  update:
    motion_dim: 32
    corr_dims: [48, 32]
    flow_dims: [16, 16]
    motion_state_dim: 16
    gru_horizontal: [5, 3]
    gru_kernel_v: 3
    gru_kernel_t: 3
    head_hidden: 32
    mask_hidden: 32
    attention_heads: 4
    conf_hidden: 32
  memory:
    qk_dim: 32
    # Ours (docs/results.md; tools/probe_memory_init.py): with PyTorch's default conv init the read-out
    # attention is uniform at init (entropy/log #keys = 1.0000, logit std 0.01), i.e. a constant.
    # Tied q/k rows at 10x make the logits a context similarity (entropy 0.43-0.81, logit std
    # 1.3-2.3), and v = F_cost makes the read-out an average of the picked frames' cost features.
    qk_init: tied
    qk_init_gain: 10.0
    v_init: identity
