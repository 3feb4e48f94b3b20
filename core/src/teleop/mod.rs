//! Teleoperator two-port models: the 1-DOF hybrid matrix (3.6) and desired impedance Z_d (3.23), the 2-DOF H-matrices (4.30–4.33) and Z_d (4.46) on a frequency grid. No optimisation (see `reduce`).
