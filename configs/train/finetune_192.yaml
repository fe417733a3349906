# The shipped (fine-tuned, 96-disparity) weights trained further at 192 disparities (issue 10, point 3):
# the network's tensors do not depend on the number of disparity bins, so the same weights start a
# 192-bin network (init_weights: a fresh optimizer and schedule) on the realistic synthetic scenes, whose
# road layouts reach 192 px, plus 30 % Middlebury 2005/2006 crops. A warm start instead of the cold v2 run
# (training/v2: 10,000 steps to 21.2 % held-out bad-2):
#   nohup .venv/bin/python -m cfpnet.train configs/train/finetune_192.yaml > runs/finetune192.log 2>&1 &
# No validation inside the run (it would cost minutes); the final step is evaluated with
# `stereopipe eval --method cfpnet --no-fusion --weights ...` on the held-out scenes.
seed: 3
out_dir: runs/finetune192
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
    - {type: dataset, path: ../shared/data/middlebury2005_2006, family: middlebury2005_2006, weight: 0.3}
  augment: {color_jitter: {}, occlude_right: {}}
validation:
  every: 0
  at_start: false
  synthetic: null
  datasets: []
optimizer: {name: adamw, lr: 3.0e-4, betas: [0.9, 0.999], weight_decay: 1.0e-4, grad_clip: null}
schedule: {name: cosine, warmup_steps: 50, decay_start: 500, min_lr: 1.0e-5}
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
