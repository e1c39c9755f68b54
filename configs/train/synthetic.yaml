# The embedded default: the tiny model on the procedural synthetic dataset, on a laptop CPU.
#   python train.py                       # this file
#   python train.py train.steps=100       # shorter
# Re-running the same command resumes from runs/synthetic_tiny/checkpoints/last.pt.
base: [../model/ppmstereo_tiny.yaml, ../data/synthetic.yaml]

run:
  name: synthetic_tiny

# 450 steps of batch 2 (900 clips of 5 frames, 64x128) so that the run fits in 15 minutes on 2
# CPU cores: the rebuilt tiny preset takes 1.2-1.8 s a step there (the range is this machine's
# drift, not the model); see the README's quick start for the measured run. lr 1e-3 (not the
# paper's 3e-4): at 200-400 steps it reached a clearly lower validation EPE than 3e-4 on the
# previous tiny model.
train:
  steps: 450
  batch_size: 2
  lr: 1.0e-3
  pct_start: 0.05
  amp: none
  device: auto
  save_every: 100
  keep_last: 2
  val_every: 225
  val_max_sequences: 4
  log_every: 10
  image_every: 50
