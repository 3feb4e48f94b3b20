//! Arm-impedance identification (3.3, 4.3): absorbed energy, perturbation onsets, per-window least squares, VAF, window sweep and selection, and a pooled estimator with confidence intervals. No I/O.
