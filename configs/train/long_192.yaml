# The long CPU run at 192 disparities (issue 10, points 3 and 4), planned across sessions: the
# 1200-step warm start (training/finetune192: held-out bad-2 17.6 % against the shipped 96-disparity
# weights' 17.4 %) trained on for 6000 more steps, at a lower peak learning rate held constant for most
# of the run (a resumed run keeps its schedule), on the realistic synthetic scenes up to 192 px plus 30 %
# Middlebury 2005/2006 crops, now with each scene's mirrored pair too (cfpnet.data.mirror: 46 real pairs).
#   nohup .venv/bin/python -m cfpnet.train configs/train/long_192.yaml > runs/long192.log 2>&1 &
# Each session's end commits the latest resume state to training/long192/ (see its README); the next
# resumes it with --resume. Only the final step is compared on the held-out table.
seed: 4
out_dir: runs/long192
init_weights: training/finetune192/weights.safetensors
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
  augment: {color_jitter: {}, occlude_right: {}}
validation:
  every: 0
  at_start: false
  synthetic: null
  datasets: []
optimizer: {name: adamw, lr: 2.0e-4, betas: [0.9, 0.999], weight_decay: 1.0e-4, grad_clip: null}
schedule: {name: cosine, warmup_steps: 100, decay_start: 4000, min_lr: 1.0e-5}
train:
  max_steps: 6000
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
