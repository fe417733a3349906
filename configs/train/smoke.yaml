# A few-minute CPU smoke run of the whole training path: synthetic data, bf16 autocast, AdamW with
# warm-up + cosine decay, validation every 50 steps (and at step 0), checkpoints every 50. The network
# is tiny (width 0.25, blocks 1/2/1, 32 disparities) so that the curve moves within 300 steps
# (about 3 minutes); its weights are not meant to be used.
#   stereopipe train configs/train/smoke.yaml --out runs/smoke
#   stereopipe train configs/train/smoke.yaml --resume runs/smoke      # continues from the latest checkpoint
seed: 1
out_dir: runs/smoke
model: {width: 0.25, blocks: [1, 2, 1], max_disparity: 32}
data:
  crop: [96, 128]
  batch_size: 2
  num_workers: 0
  sources:
    - {type: synthetic, weight: 1.0}            # scenes rendered at the crop size, disparities < 32
  augment: {color_jitter: {}, occlude_right: {prob: 0.3, size: [8, 32]}}
validation:
  every: 50
  synthetic: {count: 4, size: [96, 128], seed: 1000003}
optimizer: {name: adamw, lr: 2.0e-3, weight_decay: 1.0e-4}
schedule: {name: cosine, warmup_steps: 20, min_lr: 1.0e-4}
train:
  max_steps: 300
  accumulate: 1
  amp: auto                                      # bf16 autocast on CPU, fp16 + GradScaler on CUDA
  checkpoint_every: 50
  log_every: 10
  threads: 1                                     # on a shared, oversubscribed CPU one thread is far steadier
