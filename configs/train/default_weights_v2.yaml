# The next default weights: the long CPU run across sessions (issue 10), the paper's 192-disparity range.
#   nohup .venv/bin/python -m cfpnet.train configs/train/default_weights_v2.yaml --out runs/v2 > runs/v2.log 2>&1 &
#   nohup .venv/bin/python -m cfpnet.train configs/train/default_weights_v2.yaml --resume runs/v2 >> runs/v2.log 2>&1 &
# Checkpoints: runs/v2/checkpoints/step_N.safetensors (+ .json, + .train.pt: optimizer, scheduler, RNG),
# runs/v2/checkpoints/latest.txt names the newest; the resume is bit-exact (the data stream is a function of the
# step). Commit runs/v2/checkpoints/{latest.txt, the step it names: .safetensors .json .train.pt},
# runs/v2/train.csv, val.csv, config.yaml at the end of a session to continue in the next one.
#
# Why these settings (measured on the 2-core machine, training/THROUGHPUT.md, training/ABLATION.md):
# - network: the slim CFP-Net (as the shipped weights: half width, blocks 2/4/2, pyramid 16/8/4/2 + pools 32/16/8/4,
#   trilinear upsampling; 975,360 parameters). Per step at 192 disparities it costs 1/1.3 of the paper's blocks at
#   half width ("half192") and 1/2.6 of the paper's network (benchmarks/bench_train_step.py --networks): the shipped
#   run's curve was still falling at 4400 steps, so more steps of the slim network are the better use of CPU
#   hours here; the wider networks are for the GPU recipe (configs/train/gpu_paper.yaml).
# - max_disparity 192 (the paper's range, what KITTI needs; the acceptance asks for >= 192 at full resolution):
#   a step costs 1.94x the 96-disparity step (2.06 vs 1.06 s, new path, measured interleaved), still less than
#   the old path's 96-disparity step (2.32 s); peak memory 1.8 GiB.
# - the fast training path (train.fast, exact rewrites) + torch.compile (~1 min at the start and after each
#   resume) + one loader worker (the scenes are generated on the other core while a step computes): about 2x the
#   steps per hour of the shipped recipe at equal batch, crop and loss.
# - data: the realistic synthetic generator (textures from the Middlebury 2005/2006 left views and scikit-image,
#   curved / thin / textureless / specular layers, road layouts reaching 192 px, per-view vignetting) plus 30 %
#   real crops of the 23 Middlebury 2005/2006 scenes; the held-out families below are never trained on.
# - schedule: AdamW lr 1e-3, 200-step warm-up, constant to step 8000, cosine decay to 1e-4 over the last 2000 (20 %,
#   "the decay gave most of the final gain"; compare checkpoints only after it). 10,000 steps ~ 6 h at 2.1 s/step
#   on a quiet machine, 8-14 h at the 3-5 s/step of the shared one: several sessions.
# - checkpoint every 12 minutes of wall time (and at each validation, every 1000 steps), the latest 2 kept:
#   ~12 MB per checkpoint with training state (4 MB weights + 8 MB AdamW moments).
seed: 1
out_dir: runs/v2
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
  num_workers: 1                 # scene generation overlaps the step (the other core)
  sources:
    - {type: synthetic, weight: 1.0, options: {style: realistic, max_disparity: 192.0, vertical_shift_prob: 0.2, max_vertical_shift: 0.5}}
    - {type: dataset, path: ../shared/data/middlebury2005_2006, family: middlebury2005_2006, weight: 0.3}
  augment: {color_jitter: {}, occlude_right: {}}
validation:
  every: 1000
  at_start: false
  synthetic: {count: 8, size: [256, 320], seed: 1000003}
  datasets:                      # real scenes never trained on
    - {type: dataset, path: ../shared/data/middlebury2003, family: middlebury2003}
    - {type: dataset, path: ../shared/data/middlebury2001, family: middlebury2001}
    - {type: dataset, path: ../shared/data/middlebury2014_q, family: middlebury2014}
    - {type: dataset, path: ../shared/data/eth3d, family: eth3d}
    - {type: dataset, path: ../shared/data/kitti2015, family: kitti2015}
optimizer: {name: adamw, lr: 1.0e-3, betas: [0.9, 0.999], weight_decay: 1.0e-4, grad_clip: null}
schedule: {name: cosine, warmup_steps: 200, decay_start: 8000, min_lr: 1.0e-4}
train:
  max_steps: 10000
  accumulate: 1
  amp: auto                      # bf16 on CPUs with native bf16 (AVX512-BF16/AMX), else fp32
  fast: true
  compile: true
  checkpoint_every: 1000
  checkpoint_every_s: 720
  keep_checkpoints: 2
  log_every: 10
  progress: false
  tensorboard: false
  threads: 1
