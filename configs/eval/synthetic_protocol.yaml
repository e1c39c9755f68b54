# The synthetic test split in the paper's windows: 20 frames, stride 10, the first window keeping
# [0, 15) (docs/protocol.md), as the real-data presets. The memory ablations (scripts/ablate.py)
# evaluate here, where each query's memory holds up to 19 frames to pick from.
#   python evaluate.py --config configs/eval/synthetic_protocol.yaml
base: [synthetic.yaml]

eval:
  kernel_size: 20
  stride: null
