# The run that trains the shipped default weights (configs/train/cpu.yaml's recipe, plus real crops).
#   stereopipe train configs/train/default_weights.yaml            # runs/default
#   stereopipe train configs/train/default_weights.yaml --resume runs/default
# Training data: the synthetic generator and the 23 Middlebury 2005/2006 scenes (30 %).
# Held out for validation and never trained on: Middlebury 2001 (4 scenes), 2003 (teddy),
# 2014 quarter size (10 scenes), ETH3D playground_1l, KITTI 2015 000046 (all in ../shared/data).
#
# Why these settings (../shared/TRAINING-NOTES.md, measured on this machine):
# - network: the CFP-Net structure at half width (stages 16/32/64, 3D widths 16/16/32/32), blocks 2/4/2,
#   pyramid at 1/4 with dilations 16/8/4/2 and pools 32/16/8/4 (the paper's 64-pool would cover the whole
#   64x80 quarter-resolution map of a 256x320 crop; dilations halved with it), trilinear upsampling of the
#   final cost instead of the two transposed 3D convolutions: 1.28 s per step with bf16, 1.5 GB peak.
#   (975,360 parameters as cfpnet builds it; the notes' experiment had 822,528.)
# - crops 256x320, 96 disparities, batch 2, bf16 autocast (fp32 was 1.68 s per step): quartering the widths
#   does not make a sample cheaper, the full-resolution D x H x W upsampling/softmax/regression dominate.
# - Adam-family at lr 1e-3 (the authors' SceneFlow lr), a long constant phase, then a short cosine decay to
#   1e-4: "the learning-rate decay gave most of the final gain" (bad-2 25.3 -> 20.1 in 8 min of decay), and
#   checkpoints at a constant lr swing by 2-3 points, so only the decayed end is worth shipping.
#   AdamW with a small decoupled weight decay (1e-4); a 200-step warm-up guards the BatchNorm start.
# - planned as 7000 steps (~6 h at the 3 s/step measured on the shared machine); cut to 4400 at step 2000, so
#   that the decayed end fits the second session (steps 2000-4400 ~ 2.2 h): constant lr to step 3000, cosine
#   decay over the last 1400 steps (32 %, the notes' 8 of 52 min was 15 %). The schedule is rebuilt from this
#   file on resume, so steps 0-2000 were identical under both plans (lr 1e-3 after the warm-up).
# - data: the synthetic generator (exact GT, any disparity distribution) plus 30 % crops of the 23 real
#   Middlebury 2005/2006 scenes; the notes saw a small gain from real crops (bad-2 20.1 -> 18.6, one seed).
#   That family is therefore not part of the held-out evaluation of these weights.
seed: 1
out_dir: runs/default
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
  num_workers: 0                 # the generator takes ~0.08 s per crop, ~6 % of a step; 2 cores are busy anyway
  sources:
    - {type: synthetic, weight: 1.0, options: {max_disparity: 96.0, vertical_shift_prob: 0.2, max_vertical_shift: 0.5}}
    - {type: dataset, path: ../shared/data/middlebury2005_2006, family: middlebury2005_2006, weight: 0.3}
  augment: {color_jitter: {}, occlude_right: {}}
validation:
  every: 500
  at_start: false                # the untrained baseline costs minutes on the full real scenes
  synthetic: {count: 8, size: [256, 320], seed: 1000003}
  datasets:                      # real scenes never trained on (the notes' held-out Middlebury set and more)
    - {type: dataset, path: ../shared/data/middlebury2003, family: middlebury2003}
    - {type: dataset, path: ../shared/data/middlebury2001, family: middlebury2001}
    - {type: dataset, path: ../shared/data/middlebury2014_q, family: middlebury2014}
    - {type: dataset, path: ../shared/data/eth3d, family: eth3d}
    - {type: dataset, path: ../shared/data/kitti2015, family: kitti2015}
optimizer: {name: adamw, lr: 1.0e-3, betas: [0.9, 0.999], weight_decay: 1.0e-4, grad_clip: null}
schedule: {name: cosine, warmup_steps: 200, decay_start: 3000, min_lr: 1.0e-4}
train:
  max_steps: 4400
  accumulate: 1
  amp: auto                      # bf16 on CPUs with native bf16, else fp32; fp16 + GradScaler on CUDA
  checkpoint_every: 250          # ~5 min
  keep_checkpoints: 12
  log_every: 10
  threads: 1                     # on the shared 2-core machine one thread per process is far steadier
