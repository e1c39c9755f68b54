# DynamicStereo's recipe (facebookresearch/dynamic_stereo README, "Training"): the released
# DynamicStereo network, 384x512 crops, 5-frame clips, N = 10 training iterations, lr 3e-4,
# 200k steps, batch 1 per GPU, DynamicStereo's loss weights. Their run used one 32 GB GPU;
# here the global batch is train.batch_size x the number of processes.
#   torchrun --standalone --nproc_per_node 1 train.py --config configs/train/dynamicstereo_sceneflow.yaml
base: [sceneflow.yaml, ../model/dynamicstereo.yaml]

run:
  name: dynamicstereo_sceneflow

data:
  augment:
    crop_size: [384, 512]
    min_scale: -0.2
    max_scale: 0.4
    saturation: [0.0, 1.4]

train:
  batch_size: 1                   # per GPU, as DynamicStereo's README command
  steps: 200000
  lr: 3.0e-4
