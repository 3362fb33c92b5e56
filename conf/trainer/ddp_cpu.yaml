# Two CPU processes with gloo (what the test suite runs: same metrics as one process).
defaults:
  - default

accelerator: cpu
devices: 2
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  find_unused_parameters: false
  process_group_backend: gloo
use_distributed_sampler: true
