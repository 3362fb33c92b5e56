# lightning.pytorch.Trainer. The paper's schedule: 40 epochs. Precision: 32-true | bf16-mixed | 16-mixed.
_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
accelerator: auto
devices: 1
num_nodes: 1
max_epochs: 40
max_steps: -1
max_time: null
precision: 32-true
log_every_n_steps: 10
check_val_every_n_epoch: 1
val_check_interval: null
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
num_sanity_val_steps: 0
gradient_clip_val: null
# bit-identical CPU runs for a fixed seed (see tests/test_train.py::test_fixed_seed_is_deterministic)
deterministic: true
benchmark: false
# the summary is callbacks.model_summary (Lightning's default one would print a second)
enable_model_summary: false
enable_progress_bar: true
