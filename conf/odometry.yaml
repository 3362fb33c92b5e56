# python -m fusionvo.odometry ckpt=PATH data.root=ROOT seqs=[9,10] [batch_size=8 precision=bf16 save_depth=true]
# Runs a trained model (a fusionvo or Lightning checkpoint) over whole sequences of a KITTI-layout
# dataset; writes NN.txt trajectories (camera-to-world, KITTI format), optional depth PNGs, and
# metrics.json when <data.root>/poses/NN.txt exists.
ckpt: ???              # checkpoint path (e.g. <run_dir>/checkpoints/best.ckpt)
data:
  root: ???            # dataset root: <root>/sequences/NN/image_2, <root>/poses/NN.txt (optional)
seqs: [9, 10]          # sequences to run (ints or "09" strings)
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
