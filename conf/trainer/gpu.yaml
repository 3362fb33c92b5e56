defaults:
  - default

accelerator: gpu
devices: 1
precision: bf16-mixed
# cuDNN's deterministic kernels are slower; flip to true for bit-exact GPU reruns.
deterministic: false
benchmark: true
