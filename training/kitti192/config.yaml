seed: 5
out_dir: runs/kitti192
init_weights: default
model:
  width: 0.5
  blocks:
  - 2
  - 4
  - 2
  dilations:
  - - 16
    - 1
  - - 8
    - 1
  - - 4
    - 2
  - - 2
    - 1
  pool_sizes:
  - 32
  - 16
  - 8
  - 4
  upsampling: trilinear
  max_disparity: 192
data:
  crop:
  - 256
  - 320
  batch_size: 2
  num_workers: 1
  sources:
  - type: synthetic
    weight: 1.0
    path: null
    family: null
    size: null
    options:
      style: realistic
      max_disparity: 192.0
      vertical_shift_prob: 0.2
      max_vertical_shift: 0.5
    mirrored: false
  - type: dataset
    weight: 0.3
    path: ../shared/data/middlebury2005_2006
    family: middlebury2005_2006
    size: null
    options: {}
    mirrored: true
  - type: dataset
    weight: 0.33
    path: ../shared/data/kitti2012
    family: kitti2012
    size: null
    options: {}
    mirrored: false
  augment:
    color_jitter: {}
    occlude_right: {}
validation:
  every: 0
  at_start: false
  synthetic: null
  datasets: []
  max_pairs: null
  max_disparity: null
optimizer:
  name: adamw
  lr: 0.0001
  betas:
  - 0.9
  - 0.999
  weight_decay: 0.0001
  eps: 1.0e-08
  grad_clip: null
schedule:
  name: cosine
  warmup_steps: 50
  min_lr: 1.0e-05
  decay_start: 700
  step_size: 1000
  gamma: 0.5
  pct_start: 0.3
  div_factor: 25.0
  final_div_factor: 10000.0
train:
  max_steps: 1200
  accumulate: 1
  amp: auto
  device: auto
  checkpoint_every: 200
  keep_checkpoints: 2
  log_every: 10
  progress: false
  tensorboard: false
  sync_bn: false
  threads: 2
  deterministic: false
  time_budget_s: null
  plan_steps: 20
  reserve_s: 30.0
  checkpoint_every_s: 600.0
  export_dir: null
  fast: true
  compile: true
