# Fine-tuning the first run's weights (issue 10; the result is the shipped default since 2026-12-24): the
# same slim 96-disparity network, started from training/default/weights.safetensors (the first run's
# step 4400, shipped until then; init_weights: a fresh optimizer and schedule), trained further on the
# realistic synthetic scenes (training/ABLATION.md) plus 30 % Middlebury 2005/2006 crops, at a lower peak
# learning rate, with a second cosine decay:
#   nohup .venv/bin/python -m cfpnet.train configs/train/finetune_default.yaml > runs/finetune.log 2>&1 &
# Why: the first run's validation curve was still falling when its budget ended (training/default), and
# its decay gave most of its gain; this tests whether more steps and realistic data help the same network.
# The final checkpoint only is compared (held-out table, `stereopipe eval --weights ...`), never a
# checkpoint picked by the held-out validation below (it only monitors).
seed: 2
out_dir: runs/finetune
init_weights: training/default/weights.safetensors   # the first run (shipped until 2026-12-24)
model:
  width: 0.5
  blocks: [2, 4, 2]
  dilations: [[16, 1], [8, 1], [4, 2], [2, 1]]
  pool_sizes: [32, 16, 8, 4]
  upsampling: trilinear
  max_disparity: 96
data:
  crop: [256, 320]
  batch_size: 2
  num_workers: 1
  sources:
    - {type: synthetic, weight: 1.0, options: {style: realistic, max_disparity: 96.0, vertical_shift_prob: 0.2, max_vertical_shift: 0.5}}
    - {type: dataset, path: ../shared/data/middlebury2005_2006, family: middlebury2005_2006, weight: 0.3}
  augment: {color_jitter: {}, occlude_right: {}}
validation:
  every: 0                       # only at the end (the real scenes cost minutes)
  at_start: false
  synthetic: {count: 8, size: [256, 320], seed: 1000003}
  datasets:                      # real scenes never trained on (monitoring only)
    - {type: dataset, path: ../shared/data/middlebury2003, family: middlebury2003}
    - {type: dataset, path: ../shared/data/middlebury2001, family: middlebury2001}
    - {type: dataset, path: ../shared/data/middlebury2014_q, family: middlebury2014}
    - {type: dataset, path: ../shared/data/eth3d, family: eth3d}
    - {type: dataset, path: ../shared/data/kitti2015, family: kitti2015}
optimizer: {name: adamw, lr: 3.0e-4, betas: [0.9, 0.999], weight_decay: 1.0e-4, grad_clip: null}
schedule: {name: cosine, warmup_steps: 50, decay_start: 800, min_lr: 1.0e-5}
train:
  max_steps: 2400
  accumulate: 1
  amp: auto
  fast: true
  compile: true
  checkpoint_every: 200
  checkpoint_every_s: 600
  keep_checkpoints: 3
  log_every: 10
  progress: false
  tensorboard: false
  threads: 2
