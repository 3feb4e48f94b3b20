//! Signal processing for identification: Savitzky-Golay smoothing, zero-phase Butterworth low-pass, central-difference derivatives. Matches scipy; no I/O.
