# Synthetic KITTI-format dataset (fusionvo.data.synthetic.SyntheticConfig), the CPU default:
# 8 train (00-07), 1 val (08), 2 test (09-10) sequences of 300-500 frames at 96x320.
# Every key is a SyntheticConfig field; `version` is left to the code so generator changes re-render.
height: 96
width: 320
num_train: 8
num_val: 1
num_test: 2
frames: [300, 500]
seed: 0
supersample: 2
hard_cases: true
hard_train_every: 2
hard_val: false
hard_test: true
overexposure: true
low_light: true
repetitive: true
hard_fraction: 0.15
speed_min: 0.6
speed_max: 1.4
camera_height: 1.65
fps: 10.0
max_distance: 200.0
png_compression: 3
workers: 2
