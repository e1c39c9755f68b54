# The dropout probe (docs/memory.md): a frame t >= 1 loses its stereo signal with probability 0.3
# (its right view pixel-shuffled; never two in a row, never frame 0), in training and test alike,
# ground truth kept and the frame flagged `dropout`. Such a frame's disparity can only come from the
# other frames: what the memory is for. Training clips of 8 frames, longer than K = 5, so that the
# pick chooses during training too. No degraded frames, so that dropout is the only per-frame loss.
# The test split is 12 clips of 16 frames, each window of 16 read whole.
base: [synthetic.yaml]
data:
  synthetic:
    num_frames: 8
    eval_frames: 16
    num_test: 12
    degraded_prob: 0.0
    dropout_prob: 0.3
