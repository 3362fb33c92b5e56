# The embedded synthetic KITTI-format set (the default data): prepare_data() generates it into
# `root` on first use and reuses it while root/fingerprint.txt matches the generator settings
# under `synthetic` (from synthetic_generator/default.yaml; `synthetic_generator@data.synthetic=paper`
# for the 192x640 one). Splits come from root/splits.json unless the *_sequences below are set.
defaults:
  - synthetic_generator@synthetic: default
  - _self_

_target_: fusionvo.data.KittiOdometryDataModule
root: ${paths.data_dir}/synthetic_${.synthetic.height}x${.synthetic.width}
# network input size (divisible by 32); frames are resized to it with K scaled accordingly
height: 96
width: 320
batch_size: 8
eval_batch_size: null  # null = batch_size
num_workers: 2
train_sequences: null  # null = from splits.json
val_sequences: null
test_sequences: null
augment:
  color_jitter: true
  jitter_prob: 0.5
  brightness: 0.2
  contrast: 0.2
  saturation: 0.2
  hue: 0.1
  flip: true
  flip_prob: 0.5
num_scales: 4
# decode + resize every frame once into memory (uint8; see the log line for the size)
cache_images: true
load_depth: true
# also put the true depth of the three frames into training snippets (fusion.depth_source=ground_truth)
train_depth: false
# training snippets (t-s, t, t+s): s frames between target and sources (1: consecutive frames)
frame_stride: 1
seed: ${oc.select:seed,null}
pin_memory: null  # null = pin when CUDA is available
