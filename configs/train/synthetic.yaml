# The embedded default: the tiny model on the procedural synthetic dataset, on a laptop CPU.
#   python train.py                       # this file
#   python train.py train.steps=100       # shorter
# Re-running the same command resumes from runs/synthetic_tiny/checkpoints/last.pt.
base: [../model/ppmstereo_tiny.yaml, ../data/synthetic.yaml]

run:
  name: synthetic_tiny

# Measured with the rebuilt (released-network) tiny preset: 2.0-2.4 s per step (batch 2, 64x128,
# 5 frames, N=4) on 2 idle CPU cores over the first 40 steps, so 1000 steps take ~35 min (the
# previous network took 0.8 s). lr 1e-3 (not the paper's 3e-4): at 200-400 steps it reached a
# clearly lower validation EPE than 3e-4 on the previous tiny model.
train:
  steps: 1000
  batch_size: 2
  lr: 1.0e-3
  pct_start: 0.05
  amp: none
  device: auto
  save_every: 100
  keep_last: 2
  val_every: 500
  val_max_sequences: 4
  log_every: 10
  image_every: 50
