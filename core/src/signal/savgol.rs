//! Savitzky-Golay smoothing with scipy's default `mode='interp'` edges (thesis 3.3: order 6,
//! window 101).

use std::cell::RefCell;
use std::sync::Arc;

use nalgebra::DMatrix;
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use super::check_finite_samples;
use crate::{LarError, Result};

/// A Savitzky-Golay smoother with precomputed weights, reusable across signals.
///
/// Output sample `k` is the value at `k` of the degree-`polyorder` least-squares polynomial fit
/// to the `window` samples centred on `k` — a fixed FIR convolution. Within `window / 2`
/// samples of either end (where the centred window does not fit) it is, as in scipy's
/// `mode='interp'`, the fit to the first (last) `window` samples evaluated at `k`.
///
/// All these weights are rows of the hat matrix `P = V (VᵀV)⁻¹ Vᵀ` of the window's Vandermonde
/// matrix `V`, computed as `Q Qᵀ` from a thin QR of `V` on abscissae scaled to [-1, 1], which
/// stays well conditioned for window 101 / order 6 (raw powers reach 50⁶).
#[derive(Debug, Clone)]
pub struct SavitzkyGolay {
    window: usize,
    polyorder: usize,
    /// `window × window` hat matrix, row-major: row `j` weighs the window's samples to give
    /// the fit at its `j`-th sample. Row `window / 2` is the interior convolution kernel.
    hat: Vec<f64>,
}

impl SavitzkyGolay {
    /// Precompute the weights. Errors for an even `window` (name `window`) and for
    /// `polyorder >= window` (name `polyorder`).
    pub fn new(window: usize, polyorder: usize) -> Result<Self> {
        if window.is_multiple_of(2) {
            return Err(LarError::invalid(
                "window",
                format!("must be odd (a centred window), got {window}"),
            ));
        }
        if polyorder >= window {
            return Err(LarError::invalid(
                "polyorder",
                format!("must be < window = {window}, got {polyorder}"),
            ));
        }
        let half = window / 2;
        let scale = half.max(1) as f64;
        let vandermonde = DMatrix::from_fn(window, polyorder + 1, |i, k| {
            ((i as f64 - half as f64) / scale).powi(k as i32)
        });
        let q = vandermonde.qr().q();
        let hat_matrix = &q * q.transpose();
        let mut hat: Vec<f64> = (0..window)
            .flat_map(|r| (0..window).map(move |c| (r, c)))
            .map(|(r, c)| hat_matrix[(r, c)])
            .collect();
        // The interior kernel is even in exact arithmetic; make it exactly so (the fast
        // convolution folds x[k-j] + x[k+j]).
        let center = &mut hat[half * window..(half + 1) * window];
        for j in 1..=half {
            let even = 0.5 * (center[half - j] + center[half + j]);
            center[half - j] = even;
            center[half + j] = even;
        }
        Ok(Self {
            window,
            polyorder,
            hat,
        })
    }

    pub fn window(&self) -> usize {
        self.window
    }

    pub fn polyorder(&self) -> usize {
        self.polyorder
    }

    /// The interior convolution weights (scipy `savgol_coeffs(window, polyorder, use='dot')`):
    /// `y[k] = Σ_i coeffs[i] · x[k - window/2 + i]`.
    pub fn coeffs(&self) -> &[f64] {
        self.row(self.window / 2)
    }

    fn row(&self, j: usize) -> &[f64] {
        &self.hat[j * self.window..(j + 1) * self.window]
    }

    /// Smooth `x` (scipy `savgol_filter(x, window, polyorder)`). Errors (name `x`) when `x`
    /// has fewer than `window` samples or a non-finite sample.
    pub fn apply(&self, x: &[f64]) -> Result<Vec<f64>> {
        let mut out = vec![0.0; x.len()];
        self.apply_into(x, &mut out)?;
        Ok(out)
    }

    /// [`Self::apply`] into a caller-provided buffer of `x.len()` samples (no allocation).
    pub fn apply_into(&self, x: &[f64], out: &mut [f64]) -> Result<()> {
        let (w, half, n) = (self.window, self.window / 2, x.len());
        if n < w {
            return Err(LarError::invalid(
                "x",
                format!("needs at least window = {w} samples, got {n}"),
            ));
        }
        if out.len() != n {
            return Err(LarError::invalid(
                "out",
                format!("must have x.len() = {n} samples, got {}", out.len()),
            ));
        }
        check_finite_samples("x", x)?;

        if w >= FFT_MIN_WINDOW {
            self.convolve_fft(x, out);
        } else {
            convolve_even(&self.coeffs()[half..], x, out);
        }
        let (head, tail) = (&x[..w], &x[n - w..]);
        for j in 0..half {
            out[j] = dot(self.row(j), head);
            out[n - half + j] = dot(self.row(w - half + j), tail);
        }
        Ok(())
    }
}

/// Windows from which the interior convolution goes by FFT ([`SavitzkyGolay::convolve_fft`]):
/// below, the direct [`convolve_even`] does fewer operations.
const FFT_MIN_WINDOW: usize = 32;

/// FFT length of the overlap-save blocks for long signals (each block gives
/// `FFT_LEN - window + 1` outputs, two blocks per complex transform). Measured for window 101
/// (AVX2, best of 200) on 60 000 samples: 256: 144 µs, 512: 124 µs, 1024: 126 µs, 2048:
/// 131 µs, 4096: 160 µs, 8192: 159 µs; on 600 000 samples 512: 1.21 ms, 1024: 1.23 ms, 2048:
/// 1.25 ms. The direct [`convolve_even`] takes 292 µs and 2.91 ms, a real FFT (`realfft`,
/// one block per transform) 147 µs and 1.49 ms at 1024 (its pre- and post-processing cost
/// more than the larger complex transform). A longer block does fewer operations per output
/// but leaves the L1 cache.
const FFT_LEN: usize = 1024;

/// A complex FFT pair of one length with the spectrum of one Savitzky-Golay kernel and the
/// buffers of one block, cached per thread ([`FFT_CACHE`]).
struct FftBlock {
    window: usize,
    polyorder: usize,
    len: usize,
    forward: Arc<dyn Fft<f64>>,
    inverse: Arc<dyn Fft<f64>>,
    /// Spectrum of the kernel zero-padded to `len`, divided by `len` (the inverse transform is
    /// unnormalised).
    kernel: Vec<Complex<f64>>,
    buf: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
}

thread_local! {
    /// Plans, kernel spectra and block buffers, by (window, polyorder, FFT length): built on a
    /// thread's first smoothing with those settings and reused afterwards.
    static FFT_CACHE: RefCell<(FftPlanner<f64>, Vec<FftBlock>)> =
        RefCell::new((FftPlanner::new(), Vec::new()));
}

impl SavitzkyGolay {
    /// The FFT length for `n` samples: [`FFT_LEN`], or for a shorter signal the least power of
    /// two holding it (one block).
    fn fft_len(&self, n: usize) -> usize {
        n.next_power_of_two()
            .min(FFT_LEN.max((2 * self.window).next_power_of_two()))
    }

    /// The interior outputs `out[half..n-half]` of [`convolve_even`] by overlap-save FFT
    /// convolution: the same sums up to rounding (≈1e-15 of the signal's scale per output).
    ///
    /// Two blocks go through one complex transform, one as the real part and one as the
    /// imaginary part: the kernel is real, so the two convolutions stay apart (and no
    /// real-FFT pre- and post-processing is needed).
    fn convolve_fft(&self, x: &[f64], out: &mut [f64]) {
        let (w, half, n) = (self.window, self.window / 2, x.len());
        let len = self.fft_len(n);
        FFT_CACHE.with(|cache| {
            let (planner, blocks) = &mut *cache.borrow_mut();
            let i = match blocks
                .iter()
                .position(|b| (b.window, b.polyorder, b.len) == (w, self.polyorder, len))
            {
                Some(i) => i,
                None => {
                    blocks.push(self.fft_block(planner, len));
                    blocks.len() - 1
                }
            };
            let b = &mut blocks[i];
            // The block at `s` convolves x[s..s+len] (zero beyond n); its circular convolution
            // is the linear one at t >= w - 1, i.e. outputs out[s+half..s+len-half].
            let step = len - (w - 1);
            let samples = |s: usize| if s + w <= n { (n - s).min(len) } else { 0 };
            let mut s = 0;
            while s + w <= n {
                let (s2, m1) = (s + step, samples(s));
                let m2 = samples(s2);
                for (t, z) in b.buf.iter_mut().enumerate() {
                    let re = if t < m1 { x[s + t] } else { 0.0 };
                    let im = if t < m2 { x[s2 + t] } else { 0.0 };
                    *z = Complex::new(re, im);
                }
                b.forward.process_with_scratch(&mut b.buf, &mut b.scratch);
                for (y, h) in b.buf.iter_mut().zip(&b.kernel) {
                    *y *= h;
                }
                b.inverse.process_with_scratch(&mut b.buf, &mut b.scratch);
                let valid = &b.buf[w - 1..];
                for (o, z) in out[s + half..s + half + m1 + 1 - w].iter_mut().zip(valid) {
                    *o = z.re;
                }
                if m2 > 0 {
                    for (o, z) in out[s2 + half..s2 + half + m2 + 1 - w].iter_mut().zip(valid) {
                        *o = z.im;
                    }
                }
                s = s2 + step;
            }
        });
    }

    fn fft_block(&self, planner: &mut FftPlanner<f64>, len: usize) -> FftBlock {
        let forward = planner.plan_fft_forward(len);
        let inverse = planner.plan_fft_inverse(len);
        let scratch_len = forward
            .get_inplace_scratch_len()
            .max(inverse.get_inplace_scratch_len());
        let mut scratch = vec![Complex::new(0.0, 0.0); scratch_len];
        let scale = 1.0 / len as f64;
        let mut kernel = vec![Complex::new(0.0, 0.0); len];
        for (k, &c) in kernel.iter_mut().zip(self.coeffs()) {
            k.re = c;
        }
        forward.process_with_scratch(&mut kernel, &mut scratch);
        for k in &mut kernel {
            *k *= scale;
        }
        FftBlock {
            window: self.window,
            polyorder: self.polyorder,
            len,
            forward,
            inverse,
            kernel,
            buf: vec![Complex::new(0.0, 0.0); len],
            scratch,
        }
    }
}

/// Outputs computed together by [`convolve_even`]: independent accumulators the compiler keeps
/// in vector registers (a single serial floating-point sum can be neither vectorised nor
/// pipelined). 16 measured fastest of 8/16/32 on x86-64 baseline (SSE2).
const BLOCK: usize = 16;

/// [`convolve_even_kernel`] with AVX when the CPU has it (twice the lanes of baseline SSE2;
/// the same operations in the same order, so the same result).
fn convolve_even(c: &[f64], x: &[f64], out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: `convolve_even_avx` only needs AVX, which the running CPU has (checked just
        // above).
        #[allow(unsafe_code)]
        unsafe {
            convolve_even_avx(c, x, out);
        }
        return;
    }
    convolve_even_kernel(c, x, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn convolve_even_avx(c: &[f64], x: &[f64], out: &mut [f64]) {
    convolve_even_kernel(c, x, out);
}

/// `out[k] = c[0]·x[k] + Σ_{j=1..h} c[j]·(x[k-j] + x[k+j])` for `k` in `h..n-h`, where
/// `h = c.len() - 1` (an even kernel given by its right half). Other `out` entries untouched.
#[inline(always)]
fn convolve_even_kernel(c: &[f64], x: &[f64], out: &mut [f64]) {
    let (half, n) = (c.len() - 1, x.len());
    let mut k0 = half;
    while k0 + BLOCK <= n - half {
        let mut acc = [0.0f64; BLOCK];
        for (a, &v) in acc.iter_mut().zip(&x[k0..k0 + BLOCK]) {
            *a = c[0] * v;
        }
        for (j, &cj) in c.iter().enumerate().skip(1) {
            let lo = &x[k0 - j..k0 - j + BLOCK];
            let hi = &x[k0 + j..k0 + j + BLOCK];
            for ((a, &p), &q) in acc.iter_mut().zip(lo).zip(hi) {
                *a += cj * (p + q);
            }
        }
        out[k0..k0 + BLOCK].copy_from_slice(&acc);
        k0 += BLOCK;
    }
    for k in k0..n - half {
        out[k] = c
            .iter()
            .enumerate()
            .skip(1)
            .fold(c[0] * x[k], |s, (j, &cj)| s + cj * (x[k - j] + x[k + j]));
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(p, q)| p * q).sum()
}

/// Savitzky-Golay smoothing, identical to scipy's `savgol_filter(x, window, polyorder)`
/// (default `mode='interp'`, `deriv=0`). Thesis 3.3 uses `window = 101`, `polyorder = 6`.
///
/// Errors name `window` (even), `polyorder` (`>= window`) or `x` (shorter than `window`, or a
/// non-finite sample). To filter many signals with the same settings, build one
/// [`SavitzkyGolay`] and reuse it.
pub fn savgol_filter(x: &[f64], window: usize, polyorder: usize) -> Result<Vec<f64>> {
    SavitzkyGolay::new(window, polyorder)?.apply(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poly(c: &[f64], t: f64) -> f64 {
        c.iter().rev().fold(0.0, |acc, &ci| acc * t + ci)
    }

    #[test]
    fn preserves_polynomials_up_to_polyorder_everywhere_including_edges() {
        for &(w, p) in &[(101usize, 6usize), (31, 3), (5, 2), (7, 0)] {
            let sg = SavitzkyGolay::new(w, p).expect("valid settings");
            for deg in 0..=p {
                let c: Vec<f64> = (0..=deg).map(|i| 0.5 - 0.3 * i as f64).collect();
                let x: Vec<f64> = (0..250).map(|i| poly(&c, i as f64 / 250.0 - 0.4)).collect();
                let y = sg.apply(&x).expect("long enough");
                for (i, (a, b)) in x.iter().zip(&y).enumerate() {
                    assert!(
                        (a - b).abs() < 1e-9,
                        "w={w} p={p} deg={deg} i={i}: {a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn does_not_preserve_degree_above_polyorder() {
        let sg = SavitzkyGolay::new(31, 3).expect("valid settings");
        let x: Vec<f64> = (0..100).map(|i| (i as f64 / 10.0).powi(5)).collect();
        let y = sg.apply(&x).expect("long enough");
        let worst = x
            .iter()
            .zip(&y)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            worst > 1e-3,
            "a quintic must be smoothed by an order-3 filter"
        );
    }

    #[test]
    fn kernel_is_symmetric_sums_to_one_and_matches_the_closed_form() {
        // Window 5, order 2: the classic (-3, 12, 17, 12, -3) / 35.
        let sg = SavitzkyGolay::new(5, 2).expect("valid settings");
        let expected = [-3.0, 12.0, 17.0, 12.0, -3.0].map(|v| v / 35.0);
        for (a, b) in sg.coeffs().iter().zip(expected) {
            assert!((a - b).abs() < 1e-14);
        }
        let sg = SavitzkyGolay::new(101, 6).expect("valid settings");
        let c = sg.coeffs();
        assert!((c.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        for i in 0..101 {
            assert!((c[i] - c[100 - i]).abs() < 1e-14);
        }
    }

    #[test]
    fn reduces_white_noise_variance() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let x: Vec<f64> = (0..5000).map(|_| StandardNormal.sample(&mut rng)).collect();
        let sg = SavitzkyGolay::new(101, 6).expect("valid settings");
        let y = sg.apply(&x).expect("long enough");
        let var = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>() / v.len() as f64;
        // Interior noise gain is Σc² (< 1 for any smoother).
        let gain: f64 = sg.coeffs().iter().map(|c| c * c).sum();
        let measured = var(&y[50..4950]) / var(&x[50..4950]);
        assert!(gain < 0.1);
        assert!((measured / gain - 1.0).abs() < 0.2, "{measured} vs {gain}");
    }

    #[test]
    fn window_equal_to_length_and_window_one() {
        let x: Vec<f64> = (0..7).map(|i| (i as f64).sin()).collect();
        assert_eq!(savgol_filter(&x, 1, 0).expect("identity"), x);
        // polyorder = window - 1 interpolates exactly.
        let y = savgol_filter(&x, 7, 6).expect("exact fit");
        for (a, b) in x.iter().zip(&y) {
            assert!((a - b).abs() < 1e-12);
        }
    }

    #[test]
    fn avx_convolution_equals_the_portable_one_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            let sg = SavitzkyGolay::new(101, 6).expect("valid settings");
            let x: Vec<f64> = (0..1037).map(|i| ((i * 31) % 23) as f64 * 0.1).collect();
            let (mut a, mut b) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            convolve_even_kernel(&sg.coeffs()[50..], &x, &mut a);
            // SAFETY: AVX is present (checked above).
            #[allow(unsafe_code)]
            unsafe {
                convolve_even_avx(&sg.coeffs()[50..], &x, &mut b);
            }
            assert_eq!(a, b);
        }
    }

    /// Interior outputs of the FFT path and of the direct FIR, and their largest difference
    /// relative to the signal's scale.
    fn fft_vs_direct(sg: &SavitzkyGolay, x: &[f64]) -> f64 {
        let half = sg.window() / 2;
        let (mut a, mut b) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        sg.convolve_fft(x, &mut a);
        convolve_even(&sg.coeffs()[half..], x, &mut b);
        let scale = x.iter().map(|v| v.abs()).fold(0.0, f64::max);
        a[half..x.len() - half]
            .iter()
            .zip(&b[half..x.len() - half])
            .map(|(p, q)| (p - q).abs() / scale)
            .fold(0.0, f64::max)
    }

    #[test]
    fn fft_convolution_equals_the_direct_fir_up_to_rounding() {
        use rand::{Rng, SeedableRng};
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut worst = 0.0f64;
        for &(w, p) in &[(101usize, 6usize), (33, 4), (201, 3)] {
            let sg = SavitzkyGolay::new(w, p).expect("valid settings");
            let len = sg.fft_len(1 << 40);
            let step = len - (w - 1);
            // Exactly the window, one more, around powers of two, exactly one, two and a bit
            // blocks, and long signals.
            let mut lengths = vec![w, w + 1, w + 2, 127, 128, 129, 255, 256, 257, 1000];
            for k in [1, 2, 3] {
                lengths.extend([
                    k * step + w - 2,
                    k * step + w - 1,
                    k * step + w,
                    k * len + 1,
                ]);
            }
            lengths.extend([60_000, 60_001 + rng.random_range(0..len)]);
            for &n in lengths.iter().filter(|&&n| n >= w) {
                let noise: Vec<f64> = (0..n).map(|_| StandardNormal.sample(&mut rng)).collect();
                // White noise, and a slow signal on a large offset with a little noise.
                let offset: Vec<f64> = noise
                    .iter()
                    .enumerate()
                    .map(|(i, e)| 250.0 + (i as f64 * 0.003).sin() + 1e-3 * e)
                    .collect();
                for x in [&noise, &offset] {
                    let err = fft_vs_direct(&sg, x);
                    assert!(err < 1e-13, "w={w} p={p} n={n}: {err:.2e}");
                    worst = worst.max(err);
                    // Through the public path too (edges included), equal to the direct one.
                    let y = sg.apply(x).expect("long enough");
                    let half = w / 2;
                    let mut z = y.clone();
                    convolve_even(&sg.coeffs()[half..], x, &mut z);
                    assert_eq!(y[..half], z[..half]);
                    assert_eq!(y[n - half..], z[n - half..]);
                }
            }
        }
        eprintln!("savgol FFT vs direct FIR: max difference {worst:.2e} of the signal's scale");
    }

    #[test]
    fn rejects_bad_input_naming_the_field() {
        let x = vec![0.0; 200];
        let field = |r: Result<Vec<f64>>| r.expect_err("must fail").field().map(str::to_owned);
        assert_eq!(field(savgol_filter(&x, 100, 6)).as_deref(), Some("window"));
        assert_eq!(field(savgol_filter(&x, 7, 7)).as_deref(), Some("polyorder"));
        assert_eq!(field(savgol_filter(&x[..50], 101, 6)).as_deref(), Some("x"));
        let mut bad = x.clone();
        bad[120] = f64::INFINITY;
        assert_eq!(field(savgol_filter(&bad, 101, 6)).as_deref(), Some("x"));
        let sg = SavitzkyGolay::new(5, 2).expect("valid settings");
        let mut out = vec![0.0; 3];
        let e = sg.apply_into(&x, &mut out).expect_err("wrong out length");
        assert_eq!(e.field(), Some("out"));
    }
}
