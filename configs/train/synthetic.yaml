# The embedded default: the tiny model on the procedural synthetic dataset, on a laptop CPU.
#   python train.py                       # this file
#   python train.py train.steps=100       # shorter
# Re-running the same command resumes from runs/synthetic_tiny/checkpoints/last.pt.
base: [../model/ppmstereo_tiny.yaml, ../data/synthetic.yaml]

run:
  name: synthetic_tiny

# 900 steps of batch 1 (900 clips of 5 frames, 64x128): chosen to fit in 15 minutes on 2 CPU
# cores (two 1000-step runs took 13 min 43 s and 15 min 05 s then), but a machine of this kind can
# be 3x slower; the README's quick start gives the measured runs, with their machines. Chosen by 1-thread runs (validation
# EPE on the 8 val clips at N = 8, seeds 0 and 1): 900 steps of batch 1 reached 1.255 and 1.330 px,
# 600 of batch 2 1.224 and 1.367 (lr 1e-3: 1.430, 3e-3: 1.357), and a step of batch 1 costs 0.6x
# one of batch 2, so batch 1 trains the same model in less time. lr 2e-3 (not the paper's 3e-4).
train:
  steps: 900
  batch_size: 1
  lr: 2.0e-3
  pct_start: 0.05
  amp: none
  device: auto
  save_every: 150
  keep_last: 2
  val_every: 450
  val_max_sequences: 4
  log_every: 10
  image_every: 50
