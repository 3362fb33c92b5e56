# CPU, fp32: the same numbers on every CPU. trainer.precision=bf16-mixed is about twice as fast where the
# CPU has native bf16 kernels (AVX-512 bf16 or AMX) and many times slower where it has not (AVX2 only).
defaults:
  - default

accelerator: cpu
devices: 1
precision: 32-true
