# python -m fusionvo.export ckpt=PATH [format=onnx|pt2] [out=DIR]
# Writes the depth net and the pose net of a fusionvo checkpoint as two graphs (depth.onnx, pose.onnx),
# each with a dynamic batch axis; verify=true runs them at batch 1 and 3 against PyTorch.
ckpt: ???              # checkpoint path (e.g. <run_dir>/checkpoints/best.ckpt)
format: onnx           # onnx (ONNX Runtime, TensorRT, ...) | pt2 (torch.export program: torch.export.load)
out: null              # null: <run_dir>/export/<ckpt stem> (or <ckpt dir>/<stem>_export)
nets: [depth, pose]    # which graphs to write
batch: 2               # batch of the example inputs the graphs are traced with (the batch axis stays dynamic)
verify: true           # run each graph at batch 1 and 3 on random inputs against the PyTorch net
tolerance: 1.0e-4      # the largest |graph - PyTorch| verify accepts on any output
opset: null            # ONNX opset (null: the exporter's default)
num_threads: null      # torch intra-op threads, and ONNX Runtime's for verify (null: their defaults)
allow_import: null     # packages a plug-in pose net of the checkpoint may be imported from (docs/extending.md)

defaults:
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

hydra:
  run:
    dir: .             # Hydra writes nothing of its own: the graphs go to out
  output_subdir: null
# true: a failure prints its full traceback on the console too
debug: false
