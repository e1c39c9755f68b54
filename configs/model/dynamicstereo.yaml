# The released DynamicStereo network (facebookresearch/dynamic_stereo @c5077aa): the backbone of
# PPMStereo without its memory, context encoder, motion state or confidence head. Load the
# released weights with
#   python scripts/convert_checkpoint.py --arch dynamicstereo --src FILE --out OUT
base: [ppmstereo.yaml]
model:
  handoff: released          # the release's sign flip between scales (its weights need it)
  corr:
    pool: floor              # the release's avg-pool (an odd width drops its last column), at every width
  context:
    kind: split              # net, inp = the left feature split of each scale
  update:
    corr_mixer: false        # 1x1 conv + ReLU on the correlation
    motion_state_dim: 0
    gru_horizontal: [5]
    upsample: convex2d
    confidence: false
    memory_input: false      # GRU input [inp, F_cost]
  memory:
    policy: none
loss:
  gamma_mode: official       # gamma' = 0.9^(15/(N-1)), DynamicStereo's sequence loss
