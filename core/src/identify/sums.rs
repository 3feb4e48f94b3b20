//! The pooled estimator's two hot loops, hand-written so that every running sum stays in a
//! register and the loops vectorise: the seven sums of one delayed regressor over a
//! window ([`delay_sums`]), and a bootstrap replicate's weighted sum of the window rows
//! ([`weighted_rows`]). Both do exactly the operations, in exactly the order, of the plain
//! loops they replace (each sum over four interleaved accumulators like `pooled::dot`; each
//! replicate column summed over the windows in order), so the results are bit-identical; AVX,
//! when the CPU has it, only makes the registers wider.

/// Runs `$kernel(args…)` compiled with AVX when the running CPU has it, else as compiled.
macro_rules! with_avx {
    ($avx:ident, $kernel:ident ( $($arg:ident : $ty:ty),* ) -> $ret:ty) => {{
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx")]
        fn $avx($($arg: $ty),*) -> $ret {
            $kernel($($arg),*)
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the function only needs AVX, which the running CPU has (checked just
            // above).
            #[allow(unsafe_code)]
            return unsafe { $avx($($arg),*) };
        }
        $kernel($($arg),*)
    }};
}

/// For the delayed regressor `x4 = p − c` over a window: `[x·x4 for x in xa, xv, xp; x4·x4;
/// x4·z; Σx4; x4·tc]`, each as `pooled::dot` / `pooled::sum` computes it (four interleaved
/// accumulators, then `(a₀ + a₁) + (a₂ + a₃) + tail`). All slices have `p.len()` samples.
pub(super) fn delay_sums(x: [&[f64]; 5], p: &[f64], c: f64) -> [f64; 7] {
    let n = p.len();
    let x = x.map(|s| &s[..n]);
    let full = n / 4;
    #[cfg(target_arch = "x86_64")]
    let acc = if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: `delay_quads_avx` only needs AVX, which the running CPU has (checked just
        // above).
        #[allow(unsafe_code)]
        unsafe {
            delay_quads_avx(x, p, c, full)
        }
    } else {
        delay_quads(x, p, c, full)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let acc = delay_quads(x, p, c, full);
    let [xa, xv, xp, z, tc] = x;
    let rest = 4 * full..n;
    let q = |i: usize| p[i] - c;
    let tails = [
        rest.clone().map(|i| xa[i] * q(i)).sum::<f64>(),
        rest.clone().map(|i| xv[i] * q(i)).sum::<f64>(),
        rest.clone().map(|i| xp[i] * q(i)).sum::<f64>(),
        rest.clone().map(|i| q(i) * q(i)).sum::<f64>(),
        rest.clone().map(|i| q(i) * z[i]).sum::<f64>(),
        rest.clone().map(q).sum::<f64>(),
        rest.map(|i| q(i) * tc[i]).sum::<f64>(),
    ];
    std::array::from_fn(|s| (acc[s][0] + acc[s][1]) + (acc[s][2] + acc[s][3]) + tails[s])
}

/// The four-lane accumulators of [`delay_sums`] over the first `4 · quads` samples.
fn delay_quads(x: [&[f64]; 5], p: &[f64], c: f64, quads: usize) -> [[f64; 4]; 7] {
    let [xa, xv, xp, z, tc] = x;
    let mut acc = [[0.0f64; 4]; 7];
    for i in 0..4 * quads {
        let (k, q) = (i % 4, p[i] - c);
        acc[0][k] += xa[i] * q;
        acc[1][k] += xv[i] * q;
        acc[2][k] += xp[i] * q;
        acc[3][k] += q * q;
        acc[4][k] += q * z[i];
        acc[5][k] += q;
        acc[6][k] += q * tc[i];
    }
    acc
}

/// [`delay_quads`] with AVX intrinsics, one 4-lane register per accumulator (the compiler does
/// not vectorise the seven interleaved sums well by itself). The same operations lane by lane.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn delay_quads_avx(x: [&[f64]; 5], p: &[f64], c: f64, quads: usize) -> [[f64; 4]; 7] {
    use std::arch::x86_64::{
        __m256d, _mm_cvtsd_f64, _mm_unpackhi_pd, _mm256_add_pd, _mm256_castpd256_pd128,
        _mm256_extractf128_pd, _mm256_mul_pd, _mm256_set_pd, _mm256_set1_pd, _mm256_setzero_pd,
        _mm256_sub_pd,
    };
    macro_rules! load {
        ($s:expr, $i:expr) => {{
            let q = &$s[$i..$i + 4];
            _mm256_set_pd(q[3], q[2], q[1], q[0])
        }};
    }
    #[target_feature(enable = "avx")]
    fn lanes(v: __m256d) -> [f64; 4] {
        let (lo, hi) = (_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
        [
            _mm_cvtsd_f64(lo),
            _mm_cvtsd_f64(_mm_unpackhi_pd(lo, lo)),
            _mm_cvtsd_f64(hi),
            _mm_cvtsd_f64(_mm_unpackhi_pd(hi, hi)),
        ]
    }
    let [xa, xv, xp, z, tc] = x;
    let cv = _mm256_set1_pd(c);
    let mut s = [_mm256_setzero_pd(); 7];
    for m in 0..quads {
        let i = 4 * m;
        let q = _mm256_sub_pd(load!(p, i), cv);
        s[0] = _mm256_add_pd(s[0], _mm256_mul_pd(load!(xa, i), q));
        s[1] = _mm256_add_pd(s[1], _mm256_mul_pd(load!(xv, i), q));
        s[2] = _mm256_add_pd(s[2], _mm256_mul_pd(load!(xp, i), q));
        s[3] = _mm256_add_pd(s[3], _mm256_mul_pd(q, q));
        s[4] = _mm256_add_pd(s[4], _mm256_mul_pd(q, load!(z, i)));
        s[5] = _mm256_add_pd(s[5], q);
        s[6] = _mm256_add_pd(s[6], _mm256_mul_pd(q, load!(tc, i)));
    }
    s.map(|v| lanes(v))
}

/// Columns summed per block, in registers.
const BLOCK: usize = 32;

/// `out[j] = Σ_w t_w · rows[w · cols + j]` over the `(w, t_w)` of `drawn` in order (the
/// windows a bootstrap replicate drew, with their multiplicities; `rows` holds one row of
/// `cols` values per window, `out` has `cols`).
pub(super) fn weighted_rows(rows: &[f64], cols: usize, drawn: &[(u32, u32)], out: &mut [f64]) {
    with_avx!(weighted_rows_avx, weighted_rows_kernel(rows: &[f64], cols: usize, drawn: &[(u32, u32)], out: &mut [f64]) -> ())
}

#[inline(always)]
fn weighted_rows_kernel(rows: &[f64], cols: usize, drawn: &[(u32, u32)], out: &mut [f64]) {
    let out = &mut out[..cols];
    let full = cols / BLOCK;
    for b in 0..full {
        let j0 = b * BLOCK;
        let mut acc = [0.0f64; BLOCK];
        for &(w, t) in drawn {
            let (w, t) = (w as usize, f64::from(t));
            let row = &rows[w * cols + j0..w * cols + j0 + BLOCK];
            for k in 0..BLOCK {
                acc[k] += t * row[k];
            }
        }
        out[j0..j0 + BLOCK].copy_from_slice(&acc);
    }
    let j0 = full * BLOCK;
    let tail = &mut out[j0..];
    tail.fill(0.0);
    for &(w, t) in drawn {
        let (w, t) = (w as usize, f64::from(t));
        let row = &rows[w * cols + j0..(w + 1) * cols];
        for (acc, v) in tail.iter_mut().zip(row) {
            *acc += t * v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(n: usize, seed: f64) -> Vec<f64> {
        (0..n)
            .map(|i| ((i as f64 * 0.37 + seed).sin() * 1e3).fract() - 0.3)
            .collect()
    }

    #[test]
    fn delay_sums_equal_the_plain_dot_products_bit_for_bit() {
        fn dot(a: &[f64], b: &[f64]) -> f64 {
            let mut acc = [0.0f64; 4];
            let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
            let (ra, rb) = (ca.remainder(), cb.remainder());
            for (x, y) in ca.zip(cb) {
                for k in 0..4 {
                    acc[k] += x[k] * y[k];
                }
            }
            let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
            (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
        }
        for n in [1usize, 4, 7, 800, 803] {
            let x: Vec<Vec<f64>> = (0..5).map(|s| series(n, s as f64)).collect();
            let p = series(n, 9.0);
            let c = 0.125;
            let x4: Vec<f64> = p.iter().map(|v| v - c).collect();
            let ones = vec![1.0; n];
            let expected = [
                dot(&x[0], &x4),
                dot(&x[1], &x4),
                dot(&x[2], &x4),
                dot(&x4, &x4),
                dot(&x4, &x[3]),
                dot(&x4, &ones),
                dot(&x4, &x[4]),
            ];
            let xs = [&x[0][..], &x[1], &x[2], &x[3], &x[4]];
            assert_eq!(delay_sums(xs, &p, c), expected, "n = {n}");
            // The portable accumulators equal the AVX ones (when this CPU has AVX).
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx") {
                #[allow(unsafe_code)]
                // SAFETY: AVX is present (checked just above).
                let avx = unsafe { delay_quads_avx(xs, &p, c, n / 4) };
                assert_eq!(avx, delay_quads(xs, &p, c, n / 4));
            }
        }
    }

    #[test]
    fn weighted_rows_equal_the_plain_weighted_sum_bit_for_bit() {
        let (windows, cols) = (7, 75);
        let rows = series(windows * cols, 1.0);
        let weights = [2.0, 0.0, 1.0, 3.0, 0.0, 1.0, 1.0];
        let mut expected = vec![0.0; cols];
        for (w, &t) in weights.iter().enumerate() {
            if t != 0.0 {
                for (acc, v) in expected.iter_mut().zip(&rows[w * cols..(w + 1) * cols]) {
                    *acc += t * v;
                }
            }
        }
        let drawn: Vec<(u32, u32)> = (0u32..)
            .zip(weights)
            .filter(|&(_, t)| t != 0.0)
            .map(|(w, t)| (w, t as u32))
            .collect();
        let mut out = vec![f64::NAN; cols];
        weighted_rows(&rows, cols, &drawn, &mut out);
        assert_eq!(out, expected);
        weighted_rows_kernel(&rows, cols, &drawn, &mut out);
        assert_eq!(out, expected);
    }
}
