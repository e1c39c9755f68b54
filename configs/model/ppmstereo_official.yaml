# The released PPMStereo network (cocowy1/PPMStereo @69e9e5e), every layer and every released
# semantic: ConvNeXt-V2-Tiny + FPN context averaged with the feature split, the recurrent motion
# encoder, the two-layer horizontal GRU gates, the 3-D flow head and 3-D convex mask, time/space
# attention at 1/16, top-5 PPM with the release's formulas. Load the released weights with
#   python scripts/convert_checkpoint.py --arch ppmstereo_official --src FILE --out OUT
base: [ppmstereo.yaml]
model:
  handoff: released          # the release's sign flip between scales (its weights need it)
  corr:
    pool: floor              # the release's avg-pool (an odd width drops its last column), at every width
  memory:
    options:
      ppm:
        similarity: official     # adaptive max-pool, channel mean, cosine (transposed index)
        redundancy: official     # exp(-n_k / (sum n + T)), counts from 1, per query row
    weights: mean            # play weights S / mean(S) over the picked frames (per query)
    pe: sinusoid             # fixed sinusoid over t / (T - 1) (T = 1 guarded)
    softmax_scale: official  # constant c^-1/2 * log_12000(2c)
    qk_init: default         # PyTorch's conv init as released (our init options are not inherited)
    qk_init_gain: 1.0
    v_init: default
    alpha_init: 0.0          # the released gate starts closed (beta = zeros)
loss:
  gamma_mode: official       # gamma' = 0.9^(15/(N-1))
  conf_target: official      # exp(-0.9|e|/7) + 0.01, not detached
