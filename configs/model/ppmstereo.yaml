# PPMStereo as in the paper: the released network (DynamicStereo's backbone + PPM, paper §3)
# with the paper's PPM formulas. The sizes are spelled out so that this file documents the preset.
# The extra context encoder is the release's frozen ConvNeXt-V2-Tiny + FPN; to train from scratch
# give it local weights: model.context.weights=/path/to/convnextv2_tiny.pt (never downloaded), or
# use model.context.kind=cnn (trainable) / split (DynamicStereo's plain split).
model:
  hidden_dim: 128          # GRU hidden (net)
  context_dim: 128         # context (inp)
  train_iters: 10          # N: 5 at 1/16, 5 at 1/8, 10 at 1/4 -> 20 supervised predictions
  test_iters: 20
  handoff: released        # the flow changes sign at each scale change, as both releases compute
  encoder:
    feature_dim: 256       # = hidden_dim + context_dim (split into net, inp)
    stem_channels: 64
    stage_channels: [64, 96, 128]
    norm: instance
    sst_depth: 4
    sst_heads: 8
    time_embed_frames: 5
  context:
    kind: convnext_v2_fpn
  corr:
    impl: reg
    levels: 4
    radius: 4
    pool: floor            # the releases' avg-pool: an odd level width drops its last column. The paper
                           # preset shares the release's layers (not its weights), so this is a fidelity
                           # choice; the 1/16 features then need W >= 128 (16 * 2^(levels - 1))
  update:
    motion_dim: 128        # F_cost / value channels (126 + the 2 flow channels)
    corr_dims: [256, 192]
    flow_dims: [128, 64]
    corr_mixer: true
    motion_state_dim: 64
    gru_horizontal: [15, 5]
    gru_kernel_v: 5
    gru_kernel_t: 5
    head_hidden: 256
    mask_hidden: 256
    upsample: convex3d
    attention_1_16: true
    attention_heads: 8
    confidence: true
    conf_hidden: 128
    memory_input: true
  memory:
    policy: ppm
    k: 5
    qk_dim: 128
