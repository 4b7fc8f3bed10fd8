"""Hysteresis operators (Maxwell slip, Preisach, Prandtl-Ishlinskii), their inverses and kernels."""
