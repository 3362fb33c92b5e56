# None of fusionvo's callbacks (no best/last checkpoints of ours, no NaN guard, no RNG state, no
# progress bar): for throughput measurements. Lightning still adds its default ModelCheckpoint
# unless trainer.enable_checkpointing=false.
