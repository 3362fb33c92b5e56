# Your own video or folder of images (src/fusionvo/data/folder.py):
#   python -m fusionvo.train data=folder data.source=/path/video.mkv data.intrinsics.fov_deg=90 data.fps=10
# prepare_data() decodes it once into a KITTI-layout cache, <cache_dir>/<stem>-<hash>/ (frames at
# height x width, calib.txt with the scaled K, times.txt), reused while its fingerprint.txt matches.
# One sequence, 00: train = its first 1 - val_fraction, val = the rest, test = all of it.
_target_: fusionvo.data.folder.FolderDataModule
source: ???            # a video file (what OpenCV's FFmpeg decodes) or a folder of images (natural name order)
# Intrinsics of the source frames as stored: exactly one of fx/fy/cx/cy (pixels), calib (a KITTI
# calib.txt, its P2 row) or fov_deg (a horizontal field-of-view guess; principal point at the centre).
intrinsics:
  fx: null
  fy: null
  cx: null
  cy: null
  calib: null
  fov_deg: null
fps: null              # target frame rate: keep every round(source rate / fps)-th frame; null: every frame
source_fps: null       # the images' frame rate (needed with fps on an image folder); a video's own when null
poses: null            # optional ground truth: KITTI poses, one line a source frame (before fps subsampling)
crop: false            # true: cut the frames' centre to the aspect of height x width before resizing
val_fraction: 0.1      # the last tenth of the frames validates (0: no validation)
# Without poses there is no odometry metric: checkpoints are selected on the validation photometric
# loss (val/photometric_avg); model.select_on follows this key.
select_on: photometric
cache_dir: ${paths.data_dir}/folder_cache
# network input size (divisible by 32; 192x320 is near 16:9); frames are resized to it and K scaled
height: 192
width: 320
batch_size: 8
eval_batch_size: null  # null = batch_size
num_workers: 2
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
# decode every frame once into memory (N x height x width x 3 bytes: 6,000 frames at 192x320 are 1.1 GB)
cache_images: false
load_depth: false      # no depth ground truth
train_depth: false
# training snippets (t-s, t, t+s): s frames between target and sources (1: consecutive frames)
frame_stride: 1
seed: ${oc.select:seed,null}
pin_memory: null  # null = pin when CUDA is available
