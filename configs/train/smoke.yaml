# A few-minute CPU smoke run of the whole training path: synthetic data, bf16 autocast, AdamW with
# warm-up + cosine decay, validation every 200 steps (and at step 0), checkpoints every 200. The network
# is tiny (width 0.25, blocks 1/2/1, 32 disparities; about 4 steps/s on one free core), so 1000 steps
# take a few minutes; its weights are not meant to be used. (In 300 steps the validation EPE of this
# network does not yet fall below the untrained one's, which predicts about the mean disparity.)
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
  every: 200
  synthetic: {count: 8, size: [96, 128], seed: 1000003}
optimizer: {name: adamw, lr: 1.0e-3, weight_decay: 1.0e-4}
schedule: {name: cosine, warmup_steps: 50, min_lr: 1.0e-4}
train:
  max_steps: 1000
  accumulate: 1
  amp: auto                                      # bf16 autocast on CPU, fp16 + GradScaler on CUDA
  checkpoint_every: 200
  log_every: 10
  threads: 1                                     # on a shared, oversubscribed CPU one thread is far steadier
