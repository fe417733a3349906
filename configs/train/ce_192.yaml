# The distribution loss (issue 10): the shipped 192-disparity weights trained on with the cross-entropy of
# the disparity softmax against a Laplacian around the truth added to the authors' SmoothL1
# (loss.ce_weight, cfpnet.train.config.LossConfig), for the windowed soft-argmin and the sub-pixel
# refinement the network is read with at inference. Its ablation, configs/train/ce_192_off.yaml, is the
# same run without it (same seed, data stream and schedule); each with one thread, side by side:
#   nohup .venv/bin/python -m cfpnet.train configs/train/ce_192.yaml > runs/ce192.log 2>&1 &
#   nohup .venv/bin/python -m cfpnet.train configs/train/ce_192_off.yaml > runs/ce192_off.log 2>&1 &
# Measured 2026-12-25 (training/ce192/README.md): no gain over its ablation, both worse than the shipped
# weights on the scenes they did not train on; not shipped.
seed: 5
out_dir: runs/ce192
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
  num_workers: 0
  sources:
    - {type: synthetic, weight: 1.0, options: {style: realistic, max_disparity: 192.0, vertical_shift_prob: 0.2, max_vertical_shift: 0.5}}
    - {type: dataset, path: ../shared/data/middlebury2005_2006, family: middlebury2005_2006, weight: 0.3, mirrored: true}
  augment: {color_jitter: {}, occlude_right: {}}
validation:
  every: 0
  at_start: false
  synthetic: null
  datasets: []
optimizer: {name: adamw, lr: 1.0e-4, betas: [0.9, 0.999], weight_decay: 1.0e-4, grad_clip: null}
schedule: {name: cosine, warmup_steps: 50, decay_start: 600, min_lr: 1.0e-5}
loss: {ce_weight: 0.5, ce_scale: 1.0}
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
  threads: 1
