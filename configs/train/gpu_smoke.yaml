# CPU smoke test of configs/train/gpu_paper.yaml's recipe (tests/test_gpu_recipe.py, scripts/gpu_train.sh
# --smoke): a tiny network and crops, a 20-second budget, a checkpoint every 3 s, weights exported.
seed: 1
out_dir: /tmp/stereopipe_gpu_smoke
model: {width: 0.25, blocks: [1, 1, 1], max_disparity: 32}
data:
  crop: [64, 96]
  batch_size: 2
  num_workers: 1
  sources:
    - {type: synthetic, weight: 1.0, options: {max_disparity: 32.0}}
  augment: {color_jitter: {}}
validation:
  every: 0
  at_start: false
  synthetic: {count: 2, size: [64, 96], seed: 1000003}
  datasets: []
optimizer: {name: adamw, lr: 1.0e-3, weight_decay: 1.0e-4, grad_clip: 1.0}
schedule: {name: cosine, warmup_steps: 5, min_lr: 1.0e-5}
train:
  max_steps: 100000
  amp: auto
  device: cpu
  checkpoint_every: 0
  checkpoint_every_s: 3
  keep_checkpoints: 2
  log_every: 5
  progress: false
  tensorboard: false
  time_budget_s: 20
  reserve_s: 3
  plan_steps: 5
  threads: 1
