# CPU: bf16 autocast where the CPU has native bf16 (AMX or AVX-512 BF16 make bf16 convs several times
# faster than fp32), fp32 where it has not (AVX2 only: there bf16 runs 11-13x slower; fusionvo.utils.hardware).
defaults:
  - default

accelerator: cpu
devices: 1
precision: ${precision_auto:cpu}
