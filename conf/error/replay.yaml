# Replayed estimation errors x̂_t = x_t + σ·e_t: e from file (.pt or .npy), shape (T, n) for one
# sequence that every trial meets, or (N, T, n) for one per trial. σ² = 1 replays them as they
# are; the exact analytics and bounds (which need Gaussian errors) are skipped.
_target_: torchbr.ReplayError.from_file
file: null
