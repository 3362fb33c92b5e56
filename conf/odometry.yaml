# python -m fusionvo.odometry ckpt=PATH data.root=ROOT seqs=[9,10] [batch_size=8 precision=bf16 save_depth=true]
# Runs a trained model (a fusionvo or Lightning checkpoint) over whole sequences of a KITTI-layout
# dataset; writes NN.txt (camera-to-world, KITTI format) and NN_tum.txt (TUM format) trajectories,
# NN_topdown.png, optional depth PNGs, and metrics.json when <data.root>/poses/NN.txt exists.
# Own video or images: data.source=PATH data.intrinsics.fov_deg=90 [data.fps=10] instead of data.root.
ckpt: ???              # checkpoint path (e.g. <run_dir>/checkpoints/best.ckpt)
data:
  root: ???            # dataset root: <root>/sequences/NN/image_2, <root>/poses/NN.txt (optional)
  # A video file or folder of images instead (the keys of conf/data/folder.yaml): prepared into
  # <cache_dir> at the checkpoint's image size and run as sequence 00 (root and seqs are then unused).
  source: null
  intrinsics:          # exactly one of fx/fy/cx/cy (pixels of the source frames), calib, fov_deg
    fx: null
    fy: null
    cx: null
    cy: null
    calib: null        # a KITTI calib.txt (its P2 row)
    fov_deg: null      # a horizontal field-of-view guess in degrees
  fps: null            # keep every round(source rate / fps)-th frame; null: every frame
  source_fps: null     # the images' frame rate (image folders); a video's own when null
  poses: null          # optional ground truth: KITTI poses, one line a source frame
  crop: false          # cut the frames' centre to the checkpoint's aspect ratio before resizing
  cache_dir: ${oc.env:FUSIONVO_ROOT,.}/data/folder_cache   # the one fusionvo.train's data=folder uses
seqs: [9, 10]          # sequences to run (ints or "09" strings)
allow_import: null     # packages a checkpoint's plug-in pose net may come from (it runs their code), e.g. my_fusion
out_dir: null          # null: <run_dir>/odometry/<ckpt stem> (or <ckpt dir>/<stem>_odometry)
batch_size: 8          # frame pairs per pose-net call (the depth net runs once per frame)
precision: fp32        # fp32 | bf16 (bf16 weights, channels-last: fast on CPUs with AMX)
compile: false         # true: torch.compile of frozen copies (BN folded): 20-30 s of compiling per net and
                       # batch shape, then 7 % (fp32) - 17 % (bf16) faster at 192x640 (experiments/results/pose_inference_cpu.md)
save_depth: false      # also write depth/NN/NNNNNN.png, uint16 metres x 256
alignment: 7dof        # none | scale | 6dof | 7dof (the monocular protocol)
num_threads: null      # torch intra-op threads (null: torch's default)
progress: true         # rich progress bar

defaults:
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

hydra:
  run:
    dir: .             # Hydra writes nothing of its own: the outputs go to out_dir
  output_subdir: null
# true: a failure prints its full traceback on the console too
debug: false
