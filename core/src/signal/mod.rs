//! Signal processing for identification: Savitzky-Golay smoothing, zero-phase Butterworth
//! low-pass, central-difference derivatives. Matches scipy; no I/O.
//!
//! Thesis 3.3 (for the regression (3.8)) and 4.3 preprocess the recorded handle position and
//! force with "a Savitzky-Golay filter of order 6 and window size of 101 ... then Butterworth
//! low-pass of order 5 and cut-off 5 Hz ... velocity and acceleration by central differencing"
//! — at 1 kHz, `savgol_filter(x, 101, 6)`, `Butterworth::lowpass(5, 5.0, 1000.0)?.filtfilt`,
//! `gradient(x, 1e-3)`. These are also the settings of the scipy peer (`identify_scipy.py`),
//! and every function here reproduces its scipy/numpy counterpart:
//!
//! | here | scipy / numpy |
//! |---|---|
//! | [`savgol_filter`]`(x, w, p)` | `scipy.signal.savgol_filter(x, w, p)` (`mode='interp'`) |
//! | [`Butterworth::lowpass`]`(n, fc, fs)` | `scipy.signal.butter(n, fc / (fs / 2))` |
//! | [`Butterworth::filtfilt`] | `scipy.signal.filtfilt(b, a, x)` (`padtype='odd'`, `padlen=3*(n+1)`) |
//! | [`Butterworth::lfilter`], [`ButterworthState::step`] | `scipy.signal.lfilter(b, a, x)` |
//! | [`gradient`]`(x, dt)` | `numpy.gradient(x, dt)` (`edge_order=1`) |
//!
//! Agreement is checked against a committed scipy fixture (`core/tests/signal_scipy.rs`): to
//! ~6e-7 relative for SG 101/6 and ~1.5e-8 for `filtfilt`, both differences being scipy's own
//! rounding (its 101/6 weights come from a float lstsq on raw powers up to 50⁶; its ba-form
//! recursion is ill-conditioned at Wn = 0.01); against exact references (rational SG weights,
//! 40-digit filtfilt) this module is within ~1e-13.
//!
//! Cost on 60 000 samples (release build for baseline x86-64, running with AVX, which is
//! detected at run time and gives the same results as without): SG 101/6 ≈ 0.13 ms
//! (overlap-save FFT convolution, `rustfft`, blocks of 1024, two per complex transform; the
//! direct blocked even-kernel FIR it replaced for windows ≥ 32 took 0.29 ms, and agrees with it
//! to ~2e-15 of the signal's scale), `filtfilt` ≈ 0.14 ms
//! (block-parallel passes, see `lanes`), [`ButterworthState::step`] ≈ 5 ns.
//!
//! Hand-written, not `sci-rs`: its `savgol_filter_dyn` pads with the nearest edge value instead
//! of scipy's default `mode='interp'`, it has no ba-form `filtfilt` padding, and it panics on bad
//! input instead of returning a [`crate::LarError`].
//!
//! This module owns only these numerical kernels. It must not know about sessions, CSV columns,
//! onsets or impedance fitting (that is [`crate::identify`]), and it does no I/O.

mod butterworth;
mod gradient;
mod lanes;
mod savgol;

pub use butterworth::{Butterworth, ButterworthState, MAX_ORDER};
pub use gradient::{gradient, gradient_checked, gradient_into};
pub use savgol::{SavitzkyGolay, savgol_filter};

use crate::{LarError, Result};

/// Reject the first non-finite sample of `x`, naming `field[index]`.
pub(crate) fn check_finite_samples(field: &str, x: &[f64]) -> Result<()> {
    // A branch-free test per chunk (all exponent bits set: infinite or NaN), which vectorises,
    // unlike the early-exit search below (only run when some sample is not finite).
    const EXPONENT: u64 = 0x7ff0_0000_0000_0000;
    let all_finite = |c: &[f64]| {
        c.iter().fold(0u64, |acc, v| {
            acc | u64::from(v.to_bits() & EXPONENT == EXPONENT)
        }) == 0
    };
    if x.chunks(1024).all(all_finite) {
        return Ok(());
    }
    match x.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(LarError::invalid(
            field,
            format!("sample {i} must be finite, got {}", x[i]),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::check_finite_samples;

    #[test]
    fn check_finite_samples_names_the_first_non_finite_sample() {
        let mut x = vec![1.5; 3000];
        assert!(check_finite_samples("x", &x).is_ok());
        assert!(check_finite_samples("x", &[]).is_ok());
        for (i, bad) in [
            (0, f64::NAN),
            (1023, f64::INFINITY),
            (2999, f64::NEG_INFINITY),
        ] {
            // A later non-finite sample too: the first is named.
            let later = (i + 7).min(x.len() - 1);
            x[later] = f64::NAN;
            x[i] = bad;
            let e = check_finite_samples("x", &x).expect_err("not finite");
            assert!(e.to_string().contains(&format!("sample {i} ")), "{e}");
            x[later] = f64::MAX;
            x[i] = f64::MIN_POSITIVE;
        }
    }
}
