# The shipped 192-disparity weights (the mean of the long run's steps 2400 and 6000) trained on with real
# road frames added: the 10 KITTI 2012 training frames (sparse LiDAR ground truth of the non-occluded
# pixels, grayscale), a fifth of the draws, beside the realistic synthetic scenes and the mirrored
# Middlebury 2005/2006 pairs of the long run. The network had seen no real road scene: on KITTI 2015
# 000046 (held out) it is at 16.8 % bad-2 against SGM's 7.1 %. Cost: the fusion's KITTI 2012
# cross-validation no longer measures frames the network never saw (MODEL_CARD.md says so).
#   nohup .venv/bin/python -m cfpnet.train configs/train/kitti_192.yaml > runs/kitti192.log 2>&1 &
seed: 5
out_dir: runs/kitti192
init_weights: default
model:
  width: 0.5
  blocks: [2, 4, 2]
  dilations: [[16, 1], [8, 1], [4, 2], [2, 1]]
  pool_sizes: [32, 16, 8, 4]
  upsampling: trilinear
  max_disparity: 192
data:
  crop: [256, 320]
  batch_size: 2
  num_workers: 1
  sources:
    - {type: synthetic, weight: 1.0, options: {style: realistic, max_disparity: 192.0, vertical_shift_prob: 0.2, max_vertical_shift: 0.5}}
    - {type: dataset, path: ../shared/data/middlebury2005_2006, family: middlebury2005_2006, weight: 0.3, mirrored: true}
    - {type: dataset, path: ../shared/data/kitti2012, family: kitti2012, weight: 0.33}
  augment: {color_jitter: {}, occlude_right: {}}
validation:
  every: 0
  at_start: false
  synthetic: null
  datasets: []
optimizer: {name: adamw, lr: 1.0e-4, betas: [0.9, 0.999], weight_decay: 1.0e-4, grad_clip: null}
schedule: {name: cosine, warmup_steps: 50, decay_start: 700, min_lr: 1.0e-5}
train:
  max_steps: 1200
  accumulate: 1
  amp: auto
  fast: true
  compile: true
  checkpoint_every: 200
  checkpoint_every_s: 600
  keep_checkpoints: 2
  log_every: 10
  progress: false
  tensorboard: false
  threads: 2
