# CPU: bf16 autocast (AMX makes bf16 convs several times faster than fp32).
defaults:
  - default

accelerator: cpu
devices: 1
precision: bf16-mixed
