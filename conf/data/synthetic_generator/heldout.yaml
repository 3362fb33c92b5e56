# Held-out synthetic drives (fusionvo.heldout): two test drives of KITTI 09's and 10's lengths
# (1815 frames = 1.70 km, 950 frames = 0.92 km) that no run trains, validates or is tuned on. Their own
# seed and names (100, 101: beyond any generated set's 00-99), the hard sections of the default test
# sequences (15 % each), rendered like default.yaml. Every key is a SyntheticConfig field.
height: 96
width: 320
num_train: 0
num_val: 0
num_test: 2
frames: [300, 500]  # unused: sequence_frames gives each drive's length
sequence_frames: [1815, 950]
first_sequence: 100
seed: 9010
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
