"""Constants shared by the tests of evjax.maneuvers (typed here, not read from the code under test)."""

#: The registered manoeuvres, in the registry's order.
NAMES = [
    "paper", "step_steer", "sine_with_dwell", "double_lane_change", "constant_radius",
    "full_acceleration", "regen_braking", "split_mu_braking", "mu_step", "random",
]

N_RANDOM = 64  # one compiled builder for every random test; the first 8 are simulated
