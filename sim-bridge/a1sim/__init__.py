"""a1sim: one Unitree A1 leg in MuJoCo behind the Unitree low-level UDP protocol."""
