# The paper's SceneFlow recipe (PPMStereo §4.1, following DynamicStereo): paper model,
# 320x512 crops, 5-frame clips, N = 10 training iterations, AdamW lr 3e-4, one-cycle schedule,
# 180k steps, bf16 autocast, 8 GPUs x 2 clips ("8x A100 (batch size = 2)" read as 2 per GPU, as
# the release's README command runs it: 16 clips a step). Read from the paper's words that its
# loss and augmentation are DynamicStereo's: the normalised decay 0.9^(15/(N-1)) and the eraser
# on both views filled with the first left frame's mean (docs/training.md, the recipe table).
# The paper model's frozen ConvNeXt-V2-Tiny context needs local pretrained weights: add
# model.context.weights=/path/to/convnextv2_tiny_22k_384_ema.pt (nothing is downloaded;
# training refuses to start without them).
#
# Batch size is per process. On fewer GPUs raise train.batch_size to keep the global batch of 16
# (e.g. 4 GPUs x 4), memory permitting (docs/benchmarks.md sizes a step). Check a recipe first:
#   python train.py --config configs/train/sceneflow.yaml --dry-run
#
# Single node, 8 GPUs:
#   torchrun --standalone --nproc_per_node 8 train.py --config configs/train/sceneflow.yaml
#
# Multi-node through torchrun's c10d rendezvous, e.g. SLURM with 2 nodes x 4 GPUs
# (global batch 16 with batch_size 2):
#   #!/bin/bash
#   #SBATCH --nodes=2 --ntasks-per-node=1 --gpus-per-node=4 --cpus-per-task=32
#   head=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
#   srun torchrun --nnodes "$SLURM_NNODES" --nproc_per_node 4 \
#     --rdzv_id "$SLURM_JOB_ID" --rdzv_backend c10d --rdzv_endpoint "$head:29500" \
#     train.py --config configs/train/sceneflow.yaml
# Requeued or restarted jobs resume from runs/<name>/checkpoints/last.pt by themselves.
base: [../model/ppmstereo.yaml, ../data/sceneflow.yaml]

run:
  name: ppmstereo_sceneflow

data:
  augment:
    enabled: true
    crop_size: [320, 512]
    eraser_views: both            # DynamicStereo's eraser, which the paper follows
    eraser_fill: first_left_mean
    eraser_size: [50, 100]        # DynamicStereo's 50-99 px sides, whatever the crop

loss:
  gamma_mode: official            # DynamicStereo's 0.9^(15/(N-1)) on L_d, the loss the paper inherits
  conf_gamma_mode: paper          # L_conf weighted gamma^(N-n), as the paper writes it (sec. 3.7)

model:
  train_iters: 10

train:
  device: cuda                    # a node whose CUDA is broken fails at once (train.device=cpu to try on a CPU)
  steps: 180000
  batch_size: 2                   # per GPU: 8 x 2 = 16 clips a step
  lr: 3.0e-4
  weight_decay: 1.0e-5
  eps: 1.0e-8
  pct_start: 0.01
  clip_grad: 1.0
  amp: bf16
  compile: false
  num_workers: 8
  save_every: 5000
  keep_last: 3
  val_every: 10000
  val_max_sequences: 8
  log_every: 50
  image_every: 1000
