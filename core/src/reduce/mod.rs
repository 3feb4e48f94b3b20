//! Reduction of Z_d to a passive mass-spring-damper: coefficient L1 fit (3.29) as an LP, magnitude fit (4.58–4.59) with ζ ≥ ζ_min, and the passivity test of Theorem 1 (4.50–4.57).
