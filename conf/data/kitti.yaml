# Real KITTI odometry: python -m fusionvo.train data=kitti data.root=/path/to/dataset
# (the folder holding sequences/NN/{image_2,calib.txt} and poses/NN.txt).
_target_: fusionvo.data.KittiOdometryDataModule
root: ???
height: 192
width: 640
batch_size: 12
eval_batch_size: null  # null = batch_size
num_workers: 4
# the paper's split; set val_sequences: ["09", "10"] to select models on the test set as the
# authors did (recorded as data.val_is_test in the run's metrics)
train_sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08"]
val_sequences: []
test_sequences: ["09", "10"]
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
# 23k frames at 192x640 are ~8 GiB as uint8: off by default for KITTI
cache_images: false
load_depth: true
# also put the true depth of the three frames into training snippets (fusion.depth_source=ground_truth)
train_depth: false
# training snippets (t-s, t, t+s): s frames between target and sources (1: consecutive frames)
frame_stride: 1
seed: ${oc.select:seed,null}
pin_memory: null  # null = pin when CUDA is available
synthetic: null
