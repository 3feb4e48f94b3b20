//! Butterworth low-pass design (as `scipy.signal.butter`) and filtering: zero-phase
//! `filtfilt` (as scipy's ba-form `filtfilt`) and a streaming causal form (thesis 3.3: order 5,
//! cut-off 5 Hz at 1 kHz).
//!
//! Design follows scipy step by step: analog prototype poles `-exp(iπm/2N)`, `m = -N+1, -N+3,
//! …, N-1`; prewarped cut-off `ω = 2·fs'·tan(π·Wn/2)` with scipy's normalised `fs' = 2`;
//! bilinear transform `z = (2fs' + s)/(2fs' - s)`, `N` zeros at `z = -1`, gain
//! `k = ωᴺ / Π(2fs' - pᵢ)`. [`Butterworth::b`] and [`Butterworth::a`] are scipy's `(b, a)`.
//!
//! Filtering runs on second-order sections (each normalised to unit DC gain), not on `(b, a)`:
//! the expanded polynomial of a low, high-order filter loses precision (scipy recommends
//! `sos` for the same reason), and the sections give the streaming [`ButterworthState`] bounded
//! states. It is the same transfer function, and `filtfilt` uses ba-`filtfilt`'s padding
//! (odd extension by `3·max(len(a), len(b)) = 3(N+1)` samples) and its initial conditions
//! (`lfilter_zi` = steady state for a constant input, scaled by the first sample of each pass),
//! so it reproduces scipy `filtfilt(b, a, x)` — not `sosfiltfilt`, whose default pad length
//! differs — to rounding (checked to 1e-6 relative in `core/tests/signal_scipy.rs`).
//!
//! `filtfilt` runs each pass block-parallel ([`super::lanes`]): the record is cut into up to
//! four chunks whose recursions run side by side in SIMD lanes, each chunk after the first
//! starting from the state of a warm-up over the samples before it. The result equals the
//! one-sample-at-a-time filter to rounding (within 1e-12 of the largest sample in the tests;
//! ~1.4e-13 on the thesis filter, which is what its own rounding amounts to: the sequential
//! filter is ~1e-13 from exact arithmetic).

use num_complex::Complex64;

use super::check_finite_samples;
use super::lanes::{self, Plan};
use crate::error::positive;
use crate::{LarError, Result};

/// Highest supported order (6 second-order sections).
pub const MAX_ORDER: usize = 12;
pub(super) const MAX_SECTIONS: usize = MAX_ORDER.div_ceil(2);
/// One section's `[b0, b1, b2, a1, a2]`.
pub(super) type SectionCoeffs = [f64; 5];

/// A digital Butterworth low-pass filter, designed like `scipy.signal.butter(order, Wn)` with
/// `Wn = cutoff_hz / (sample_rate_hz / 2)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Butterworth {
    order: usize,
    cutoff_hz: f64,
    sample_rate_hz: f64,
    b: Vec<f64>,
    a: Vec<f64>,
    /// Second-order sections `[b0, b1, b2, 1, a1, a2]`, each with unit DC gain; a first-order
    /// section (odd order) has `b2 = a2 = 0`.
    sos: Vec<[f64; 6]>,
    /// Warm-up length of the block-parallel passes (see [`lanes`]).
    warmup: usize,
}

impl Butterworth {
    /// Design the low-pass. Errors: `order` outside `1..=12`, `sample_rate_hz` not finite and
    /// > 0, `cutoff_hz` not finite or outside `(0, sample_rate_hz / 2)`.
    pub fn lowpass(order: usize, cutoff_hz: f64, sample_rate_hz: f64) -> Result<Self> {
        if !(1..=MAX_ORDER).contains(&order) {
            return Err(LarError::invalid(
                "order",
                format!("must be in 1..={MAX_ORDER}, got {order}"),
            ));
        }
        positive("sample_rate_hz", sample_rate_hz)?;
        let nyquist_hz = sample_rate_hz / 2.0;
        if !(cutoff_hz.is_finite() && cutoff_hz > 0.0 && cutoff_hz < nyquist_hz) {
            return Err(LarError::invalid(
                "cutoff_hz",
                format!("must be finite and in (0, {nyquist_hz}) Hz (Nyquist), got {cutoff_hz}"),
            ));
        }
        let wn = cutoff_hz / nyquist_hz;

        // scipy.signal.butter: buttap -> lp2lp_zpk -> bilinear_zpk (fs = 2) -> zpk2tf.
        let fs2 = 4.0; // 2 * fs with scipy's normalised fs = 2
        let warped = fs2 * (std::f64::consts::PI * wn / 2.0).tan();
        let n = order as f64;
        let analog_pole = |m: i64| {
            -Complex64::from_polar(1.0, std::f64::consts::PI * m as f64 / (2.0 * n)) * warped
        };
        let ms: Vec<i64> = (0..order)
            .map(|i| 2 * i as i64 - order as i64 + 1)
            .collect();
        let analog: Vec<Complex64> = ms.iter().map(|&m| analog_pole(m)).collect();
        let digital: Vec<Complex64> = analog.iter().map(|&p| (fs2 + p) / (fs2 - p)).collect();
        let denom: Complex64 = analog.iter().map(|&p| fs2 - p).product();
        let k = warped.powi(order as i32) * (Complex64::new(1.0, 0.0) / denom).re;

        let b = binomial_row(order).into_iter().map(|c| k * c).collect();
        let a = poly_from_roots(&digital);

        // Sections: the real pole (odd order) first, then conjugate pairs from the one
        // farthest from the unit circle to the nearest (scipy's ordering convention).
        let mut sos = Vec::with_capacity(order.div_ceil(2));
        if order % 2 == 1 {
            let r = ((fs2 + analog_pole(0)) / (fs2 - analog_pole(0))).re;
            let g = (1.0 - r) / 2.0;
            sos.push([g, g, 0.0, 1.0, -r, 0.0]);
        }
        let mut pairs: Vec<Complex64> = ms
            .iter()
            .filter(|&&m| m > 0)
            .map(|&m| (fs2 + analog_pole(m)) / (fs2 - analog_pole(m)))
            .collect();
        pairs.sort_by(|p, q| p.norm().total_cmp(&q.norm()));
        for p in pairs {
            let (a1, a2) = (-2.0 * p.re, p.norm_sqr());
            let g = (1.0 + a1 + a2) / 4.0;
            sos.push([g, 2.0 * g, g, 1.0, a1, a2]);
        }

        let coeffs: Vec<SectionCoeffs> =
            sos.iter().map(|s| [s[0], s[1], s[2], s[4], s[5]]).collect();
        let warmup = lanes::warmup_len(&coeffs);
        Ok(Self {
            order,
            cutoff_hz,
            sample_rate_hz,
            b,
            a,
            sos,
            warmup,
        })
    }

    pub fn order(&self) -> usize {
        self.order
    }

    pub fn cutoff_hz(&self) -> f64 {
        self.cutoff_hz
    }

    pub fn sample_rate_hz(&self) -> f64 {
        self.sample_rate_hz
    }

    /// Numerator, descending powers of `z⁻¹` (scipy `b`, length `order + 1`).
    pub fn b(&self) -> &[f64] {
        &self.b
    }

    /// Denominator, descending powers of `z⁻¹`, `a[0] = 1` (scipy `a`, length `order + 1`).
    pub fn a(&self) -> &[f64] {
        &self.a
    }

    /// Second-order sections `[b0, b1, b2, 1, a1, a2]` (scipy layout) whose cascade equals
    /// `b / a`. Each has unit DC gain, so the split of the gain and the pairing of zeros differ
    /// from scipy's `butter(..., output='sos')`; the product does not.
    pub fn sos(&self) -> &[[f64; 6]] {
        &self.sos
    }

    /// Pad length of [`Self::filtfilt`]: scipy's `3 * max(len(a), len(b)) = 3 (order + 1)`.
    pub fn padlen(&self) -> usize {
        3 * (self.order + 1)
    }

    /// Complex gain `H(e^{iω})`, `ω = 2π freq_hz / sample_rate_hz`.
    pub fn frequency_response(&self, freq_hz: f64) -> Complex64 {
        let w = 2.0 * std::f64::consts::PI * freq_hz / self.sample_rate_hz;
        let z1 = Complex64::from_polar(1.0, -w);
        let z2 = z1 * z1;
        self.sos
            .iter()
            .map(|s| (s[0] + z1 * s[1] + z2 * s[2]) / (1.0 + z1 * s[4] + z2 * s[5]))
            .product()
    }

    /// A causal streaming filter with zero initial state (see [`ButterworthState`]).
    pub fn state(&self) -> ButterworthState {
        let mut coeffs = [[0.0; 5]; MAX_SECTIONS];
        for (c, s) in coeffs.iter_mut().zip(&self.sos) {
            *c = [s[0], s[1], s[2], s[4], s[5]];
        }
        ButterworthState {
            coeffs,
            z: [[0.0; 2]; MAX_SECTIONS],
            sections: self.sos.len(),
        }
    }

    /// Causal filtering from rest, as scipy `lfilter(b, a, x)` (no initial conditions).
    /// Errors (name `x`) for a non-finite sample.
    pub fn lfilter(&self, x: &[f64]) -> Result<Vec<f64>> {
        check_finite_samples("x", x)?;
        let mut state = self.state();
        Ok(x.iter().map(|&v| state.step(v)).collect())
    }

    /// Zero-phase forward-backward filtering, as scipy `filtfilt(b, a, x)` with its defaults
    /// (`padtype='odd'`, `padlen = 3 (order + 1)`, initial conditions from `lfilter_zi`).
    /// The magnitude response is `|H|²` (−6 dB at the cut-off), the phase is zero.
    /// Errors (name `x`) when `x.len() <= padlen` (as scipy) or a sample is non-finite.
    pub fn filtfilt(&self, x: &[f64]) -> Result<Vec<f64>> {
        let mut out = Vec::new();
        self.filtfilt_into(x, &mut out)?;
        Ok(out)
    }

    /// [`Self::filtfilt`] into `out` (cleared first, then `x.len()` samples), reusing its
    /// capacity: no allocation once `out` has held `x.len() + 2 · padlen` samples.
    pub fn filtfilt_into(&self, x: &[f64], out: &mut Vec<f64>) -> Result<()> {
        let (n, pad) = (x.len(), self.padlen());
        if n <= pad {
            return Err(LarError::invalid(
                "x",
                format!("needs more than padlen = {pad} samples for filtfilt, got {n}"),
            ));
        }
        check_finite_samples("x", x)?;

        odd_extension(x, pad, out);
        self.filtfilt_extended(&mut [&mut out[..]]);
        out.drain(..pad);
        out.truncate(n);
        Ok(())
    }

    /// [`Self::filtfilt`] in place of a signal written between two margins: `buf` holds
    /// `padlen` samples (ignored), the signal `x`, and `padlen` samples (ignored); on return it
    /// holds `filtfilt(x)`. For a caller that produces `x` itself (the identification's
    /// smoothing writes straight into the margins' middle), this saves copying it. Errors
    /// (name `x`) as [`Self::filtfilt`], or when `buf` is shorter than the two margins.
    pub fn filtfilt_between_margins(&self, buf: &mut Vec<f64>) -> Result<()> {
        let pad = self.padlen();
        let n = buf.len().saturating_sub(2 * pad);
        if n <= pad {
            return Err(LarError::invalid(
                "x",
                format!("needs more than padlen = {pad} samples for filtfilt, got {n}"),
            ));
        }
        check_finite_samples("x", &buf[pad..pad + n])?;
        // The odd extension, in place (as `odd_extension`).
        let (first, last) = (buf[pad], buf[pad + n - 1]);
        for i in 1..=pad {
            buf[pad - i] = 2.0 * first - buf[pad + i];
            buf[pad + n - 1 + i] = 2.0 * last - buf[pad + n - 1 - i];
        }
        self.filtfilt_extended(&mut [&mut buf[..]]);
        buf.drain(..pad);
        buf.truncate(n);
        Ok(())
    }

    /// Both passes of `filtfilt` over odd-extended signals (equal lengths) in place.
    fn filtfilt_extended(&self, exts: &mut [&mut [f64]]) {
        let st = self.state();
        let coeffs = &st.coeffs[..st.sections];
        let plan = Plan::new(exts[0].len(), self.warmup);
        let steady = |x0: f64| {
            let mut s = st.clone();
            s.reset_steady(x0);
            s.z
        };
        let init: Vec<_> = exts.iter().map(|e| steady(e[0])).collect();
        lanes::pass(coeffs, plan, exts, &init, false);
        let init: Vec<_> = exts.iter().map(|e| steady(e[e.len() - 1])).collect();
        lanes::pass(coeffs, plan, exts, &init, true);
    }

    /// [`Self::filtfilt`] one sample after the other (the reference for the block-parallel
    /// passes).
    #[cfg(test)]
    fn filtfilt_sequential(&self, x: &[f64]) -> Vec<f64> {
        let (n, pad) = (x.len(), self.padlen());
        let mut ext = Vec::new();
        odd_extension(x, pad, &mut ext);
        let mut state = self.state();
        state.reset_steady(ext[0]);
        for v in ext.iter_mut() {
            *v = state.step(*v);
        }
        state.reset_steady(ext[ext.len() - 1]);
        for v in ext.iter_mut().rev() {
            *v = state.step(*v);
        }
        ext.drain(..pad);
        ext.truncate(n);
        ext
    }
}

/// scipy's odd extension into `ext` (cleared first): `2·x[0] - x[pad..0]`, `x`,
/// `2·x[n-1] - x[n-2..n-2-pad]`.
fn odd_extension(x: &[f64], pad: usize, ext: &mut Vec<f64>) {
    let n = x.len();
    ext.clear();
    ext.reserve(n + 2 * pad);
    ext.extend((1..=pad).rev().map(|i| 2.0 * x[0] - x[i]));
    ext.extend_from_slice(x);
    ext.extend((1..=pad).map(|i| 2.0 * x[n - 1] - x[n - 1 - i]));
}

impl Butterworth {
    /// [`Self::filtfilt`] of several equally long channels at once, bit-identical to filtering
    /// each alone (the chunks of all channels share the SIMD lanes of the block-parallel
    /// passes). Errors name `x[i]` for the offending channel.
    pub fn filtfilt_many<const N: usize>(&self, xs: [&[f64]; N]) -> Result<[Vec<f64>; N]> {
        let pad = self.padlen();
        let n = xs.first().map_or(0, |x| x.len());
        for (c, x) in xs.iter().enumerate() {
            let field = format!("x[{c}]");
            if x.len() != n {
                return Err(LarError::invalid(
                    field,
                    format!("has {} samples, x[0] has {n}", x.len()),
                ));
            }
            if n <= pad {
                return Err(LarError::invalid(
                    field,
                    format!("needs more than padlen = {pad} samples for filtfilt, got {n}"),
                ));
            }
            check_finite_samples(&field, x)?;
        }
        let mut ext: [Vec<f64>; N] = std::array::from_fn(|c| {
            let mut e = Vec::new();
            odd_extension(xs[c], pad, &mut e);
            e
        });
        let mut views: Vec<&mut [f64]> = ext.iter_mut().map(|e| &mut e[..]).collect();
        if !views.is_empty() {
            self.filtfilt_extended(&mut views);
        }
        for e in &mut ext {
            e.drain(..pad);
            e.truncate(n);
        }
        Ok(ext)
    }
}

/// The streaming (causal, one sample at a time) form of a [`Butterworth`] filter, for the
/// agent's 1 kHz loop: a cascade of transposed direct-form II sections in fixed-size arrays, so
/// [`Self::step`] neither allocates nor branches on the data. Obtain it with
/// [`Butterworth::state`].
///
/// The filter is causal, so it lags (order 5 at 5 Hz: group delay ≈ 0.10 s at low frequency,
/// 0.16 s at the cut-off); use [`Butterworth::filtfilt`] offline. A non-finite input poisons
/// the state; [`Self::reset`] or [`Self::reset_steady`] recovers.
#[derive(Debug, Clone, PartialEq)]
pub struct ButterworthState {
    /// Per section `[b0, b1, b2, a1, a2]`.
    coeffs: [[f64; 5]; MAX_SECTIONS],
    z: [[f64; 2]; MAX_SECTIONS],
    sections: usize,
}

impl ButterworthState {
    /// Filter one sample, returning the output sample.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        let mut u = x;
        for (c, z) in self.coeffs[..self.sections]
            .iter()
            .zip(&mut self.z[..self.sections])
        {
            let y = c[0] * u + z[0];
            z[0] = c[1] * u - c[3] * y + z[1];
            z[1] = c[2] * u - c[4] * y;
            u = y;
        }
        u
    }

    /// Back to rest (zero state), as if the input had always been 0.
    pub fn reset(&mut self) {
        self.z = [[0.0; 2]; MAX_SECTIONS];
    }

    /// The steady state for a constant input `x0` (scipy `lfilter_zi(b, a) * x0`): the next
    /// outputs are `x0` for as long as the input stays `x0`, so filtering starts without a
    /// transient.
    pub fn reset_steady(&mut self, x0: f64) {
        let mut u = x0;
        for (c, z) in self.coeffs[..self.sections]
            .iter()
            .zip(&mut self.z[..self.sections])
        {
            let y = u * (c[0] + c[1] + c[2]) / (1.0 + c[3] + c[4]);
            *z = [y - c[0] * u, c[2] * u - c[4] * y];
            u = y;
        }
    }
}

/// Row `n` of Pascal's triangle: coefficients of `(1 + z⁻¹)ⁿ` (numpy `poly([-1] * n)`).
fn binomial_row(n: usize) -> Vec<f64> {
    let mut row = vec![1.0];
    for _ in 0..n {
        let mut next = vec![1.0; row.len() + 1];
        for i in 1..row.len() {
            next[i] = row[i - 1] + row[i];
        }
        row = next;
    }
    row
}

/// Real coefficients (descending powers, leading 1) of `Π (z - rᵢ)` for roots closed under
/// conjugation, expanded in the same order as numpy `poly`.
fn poly_from_roots(roots: &[Complex64]) -> Vec<f64> {
    let mut c = vec![Complex64::new(1.0, 0.0)];
    for &r in roots {
        c.push(Complex64::new(0.0, 0.0));
        for i in (1..c.len()).rev() {
            let prev = c[i - 1];
            c[i] -= r * prev;
        }
    }
    c.into_iter().map(|v| v.re).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn thesis_filter() -> Butterworth {
        Butterworth::lowpass(5, 5.0, 1000.0).expect("valid design")
    }

    #[test]
    fn dc_gain_one_and_cutoff_gain_half_power() {
        for order in 1..=MAX_ORDER {
            for &(fc, fs) in &[(5.0, 1000.0), (100.0, 1000.0), (0.3, 50.0)] {
                let f = Butterworth::lowpass(order, fc, fs).expect("valid design");
                let dc = f.frequency_response(0.0);
                assert!(
                    (dc.re - 1.0).abs() < 1e-9 && dc.im.abs() < 1e-9,
                    "{order} {dc}"
                );
                let at_cutoff = f.frequency_response(fc).norm();
                assert!(
                    (at_cutoff - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-9,
                    "order {order} fc {fc}: |H| = {at_cutoff}"
                );
                // Zeros at Nyquist.
                assert!(f.frequency_response(fs / 2.0).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn ba_equals_sos_cascade_and_is_monotone() {
        let f = thesis_filter();
        let (b, a) = (f.b(), f.a());
        assert_eq!((b.len(), a.len()), (6, 6));
        assert_eq!(a[0], 1.0);
        // Evaluate b/a directly and compare with the section product.
        for &freq in &[0.0, 1.0, 4.0, 5.0, 10.0, 80.0, 300.0] {
            let z1 = Complex64::from_polar(1.0, -2.0 * std::f64::consts::PI * freq / 1000.0);
            let eval = |c: &[f64]| {
                c.iter()
                    .rev()
                    .fold(Complex64::new(0.0, 0.0), |acc, &ci| acc * z1 + ci)
            };
            let h_ba = eval(b) / eval(a);
            let h_sos = f.frequency_response(freq);
            assert!(
                (h_ba - h_sos).norm() < 1e-7 * h_sos.norm().max(1e-3),
                "{freq}"
            );
        }
        let mut last = 1.0 + 1e-12;
        for i in 0..500 {
            let g = f.frequency_response(i as f64).norm();
            assert!(g <= last, "Butterworth is monotone");
            last = g;
        }
    }

    #[test]
    fn filtfilt_is_zero_phase_on_a_slow_sine() {
        let f = thesis_filter();
        let x: Vec<f64> = (0..10_000)
            .map(|i| (2.0 * std::f64::consts::PI * 0.5 * i as f64 / 1000.0).sin())
            .collect();
        let y = f.filtfilt(&x).expect("long enough");
        let gain = f.frequency_response(0.5).norm_sqr();
        // Once the end transients have decayed (slowest pole |p| ≈ 0.990 per sample, so
        // 0.99^2500 ≈ 1e-11): y = |H|² x with no shift.
        for i in 2500..7500 {
            assert!(
                (y[i] - gain * x[i]).abs() < 1e-9,
                "i={i}: {} vs {}",
                y[i],
                gain * x[i]
            );
        }
        // The causal filter, in contrast, lags.
        let causal = f.lfilter(&x).expect("finite");
        let lag_err = (2500..7500)
            .map(|i| (causal[i] - x[i]).abs())
            .fold(0.0, f64::max);
        assert!(lag_err > 1e-2);
    }

    #[test]
    fn filtfilt_keeps_constants_and_ramps_away_from_the_ends() {
        let f = thesis_filter();
        let c = f.filtfilt(&[2.5; 100]).expect("long enough");
        assert!(c.iter().all(|v| (v - 2.5).abs() < 1e-9));
        // A ramp leaves the causal pass delayed by the group delay at DC and the backward pass
        // undoes it: exact away from the end transients (the initial conditions match the
        // value, not the slope, so the ends are not exact — in scipy neither).
        let line: Vec<f64> = (0..6000).map(|i| 0.1 + 0.002 * i as f64).collect();
        let y = f.filtfilt(&line).expect("long enough");
        for i in 2000..4000 {
            assert!((line[i] - y[i]).abs() < 1e-9, "{} vs {}", line[i], y[i]);
        }
    }

    #[test]
    fn streaming_step_response_and_resets() {
        let f = thesis_filter();
        let mut s = f.state();
        let ys: Vec<f64> = (0..3000).map(|_| s.step(1.0)).collect();
        assert!(ys[0].abs() < 1e-6, "causal filter starts from rest");
        assert!((ys[2999] - 1.0).abs() < 1e-6, "unit DC gain");
        s.reset();
        assert_eq!(s.step(0.0), 0.0);
        s.reset_steady(-3.0);
        for _ in 0..10 {
            assert!((s.step(-3.0) + 3.0).abs() < 1e-12);
        }
        assert_eq!(f.lfilter(&ys[..5]).expect("finite").len(), 5);
    }

    #[test]
    fn filtfilt_many_is_bit_identical_to_one_channel_at_a_time() {
        let bw = thesis_filter();
        let a: Vec<f64> = (0..3000)
            .map(|i| (i as f64 * 0.013).sin() + (i % 7) as f64)
            .collect();
        let b: Vec<f64> = (0..3000).map(|i| (i as f64 * 0.002).cos() * 3.0).collect();
        let [fa, fb] = bw.filtfilt_many([&a, &b]).expect("valid");
        assert_eq!(fa, bw.filtfilt(&a).expect("valid"));
        assert_eq!(fb, bw.filtfilt(&b).expect("valid"));
        let err = bw
            .filtfilt_many([&a, &b[..10]])
            .expect_err("length mismatch");
        assert_eq!(err.field(), Some("x[1]"));
    }

    #[test]
    fn block_parallel_passes_equal_the_sequential_filter_to_rounding() {
        // Lengths with and without a head (n mod chunks), short enough for one chunk and long
        // enough for four; orders with a first-order section and without.
        for &(order, fc) in &[(5, 5.0), (2, 20.0), (4, 50.0), (12, 100.0), (1, 5.0)] {
            let f = Butterworth::lowpass(order, fc, 1000.0).expect("valid design");
            for &n in &[19usize, 500, 9_001, 40_000, 60_003, 123_457] {
                if n <= f.padlen() {
                    continue;
                }
                let x: Vec<f64> = (0..n)
                    .map(|i| {
                        let t = i as f64 * 1e-3;
                        0.3 + (7.0 * t).sin()
                            + 0.2 * (91.0 * t).cos()
                            + ((i * 7919) % 13) as f64 * 0.01
                    })
                    .collect();
                let ours = f.filtfilt(&x).expect("long enough");
                let reference = f.filtfilt_sequential(&x);
                let scale = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let worst = ours
                    .iter()
                    .zip(&reference)
                    .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                // Both are rounding: a chunk's start state differs from the sequential one in
                // the last bits, which this 5 Hz filter amplifies about as much as its own
                // rounding (the sequential filter is ~1e-13 from exact arithmetic on the
                // scipy fixture).
                assert!(worst <= 1e-12 * scale, "order {order} n {n}: {worst:e}");
            }
        }
    }

    #[test]
    fn filtfilt_between_margins_equals_filtfilt() {
        let f = thesis_filter();
        let pad = f.padlen();
        let x: Vec<f64> = (0..20_000).map(|i| (i as f64 * 0.01).sin() + 0.5).collect();
        let mut buf = vec![f64::NAN; pad];
        buf.extend_from_slice(&x);
        buf.extend(std::iter::repeat_n(f64::NAN, pad));
        f.filtfilt_between_margins(&mut buf).expect("long enough");
        assert_eq!(buf, f.filtfilt(&x).expect("long enough"));
        let mut short = vec![0.0; 2 * pad + pad];
        let e = f
            .filtfilt_between_margins(&mut short)
            .expect_err("too short");
        assert_eq!(e.field(), Some("x"));
    }

    #[test]
    fn rejects_bad_designs_and_inputs_naming_the_field() {
        let field = |r: Result<Butterworth>| r.expect_err("must fail").field().map(str::to_owned);
        assert_eq!(
            field(Butterworth::lowpass(0, 5.0, 1e3)).as_deref(),
            Some("order")
        );
        assert_eq!(
            field(Butterworth::lowpass(13, 5.0, 1e3)).as_deref(),
            Some("order")
        );
        assert_eq!(
            field(Butterworth::lowpass(5, 500.0, 1e3)).as_deref(),
            Some("cutoff_hz")
        );
        assert_eq!(
            field(Butterworth::lowpass(5, 0.0, 1e3)).as_deref(),
            Some("cutoff_hz")
        );
        assert_eq!(
            field(Butterworth::lowpass(5, f64::NAN, 1e3)).as_deref(),
            Some("cutoff_hz")
        );
        assert_eq!(
            field(Butterworth::lowpass(5, 5.0, f64::INFINITY)).as_deref(),
            Some("sample_rate_hz")
        );
        assert_eq!(
            field(Butterworth::lowpass(5, 5.0, -1.0)).as_deref(),
            Some("sample_rate_hz")
        );
        let f = thesis_filter();
        assert_eq!(f.padlen(), 18);
        assert_eq!(
            f.filtfilt(&[0.0; 18]).expect_err("too short").field(),
            Some("x")
        );
        assert!(f.filtfilt(&[0.0; 19]).is_ok());
        let mut reused = vec![7.0; 3];
        f.filtfilt_into(&[1.0; 40], &mut reused)
            .expect("long enough");
        assert_eq!(reused.len(), 40);
        assert!(reused.iter().all(|v| (v - 1.0).abs() < 1e-12));
        let mut x = vec![0.0; 50];
        x[3] = f64::NAN;
        assert_eq!(f.filtfilt(&x).expect_err("nan").field(), Some("x"));
        assert_eq!(f.lfilter(&x).expect_err("nan").field(), Some("x"));
    }
}
