# Self-normalised importance sampling of the Gibbs measure (mode mean: MPPI with λ = 1/β).
_target_: torchbr.ImportanceSampling
num_samples: 1024
mode: sample
warm_start: false
backend: eager       # eager | looped | compiled | auto (auto: looped under a warm start)
