"""Training-side code of touchdown: loaders that turn the paper's window files and raw
motion-capture logs into 20-point trajectories exactly as the Rust pipeline does."""
