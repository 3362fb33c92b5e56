# python -m fusionvo.heldout ckpt=RUN/checkpoints/best.ckpt [out_dir=DIR batch_size=8 precision=bf16]
# Runs a checkpoint over the held-out drives (data/heldout.yaml: generated into their own root on
# first use, reused while the fingerprint matches); writes <out_dir>/heldout.json and the
# trajectories under <out_dir>/heldout/ (fusionvo.heldout).
defaults:
  - paths: default
  - data: heldout
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

ckpt: ???              # checkpoint path (e.g. <run_dir>/checkpoints/best.ckpt)
out_dir: null          # null: the checkpoint's run dir (<run_dir> of <run_dir>/checkpoints/X.ckpt)
# render the drives at the checkpoint's input size (data.synthetic.height/width and the root follow it)
size_from_checkpoint: true
allow_import: null     # packages a checkpoint's plug-in pose net may come from (it runs their code)
batch_size: 8          # frame pairs per pose-net call
precision: fp32        # fp32 | bf16
alignment: 7dof        # none | scale | 6dof | 7dof (the monocular protocol)
num_threads: null      # torch intra-op threads (null: torch's default)
progress: true         # rich progress bars (generation and odometry)

hydra:
  run:
    dir: .             # Hydra writes nothing of its own: the outputs go to out_dir
  output_subdir: null
# true: a failure prints its full traceback on the console too
debug: false
