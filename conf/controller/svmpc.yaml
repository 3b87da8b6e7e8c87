# The paper's SV-MPC: 16 particles, 2000 Adam steps at lr 0.1, ∞-norm clip 1, median bandwidth.
_target_: torchbr.SVMPC
num_particles: 16
iterations: 2000
lr: 0.1
clip: 1.0
bandwidth: median
optimizer: adam
warm_start: false
variant: standard    # standard | paper (exactly what the paper's code runs)
backend: eager       # eager | compiled | native | auto
