//! The pooled estimator's two hot loops, hand-written so that the compiler keeps every running
//! sum in registers and vectorises across them: the seven sums of one delayed regressor over a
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
/// x4·z; Σx4; x4·tc]`, each as `pooled::dot` / `pooled::sum` computes it. All slices have
/// `p.len()` samples.
pub(super) fn delay_sums(x: [&[f64]; 5], p: &[f64], c: f64) -> [f64; 7] {
    with_avx!(delay_sums_avx, delay_sums_kernel(x: [&[f64]; 5], p: &[f64], c: f64) -> [f64; 7])
}

#[inline(always)]
fn delay_sums_kernel(x: [&[f64]; 5], p: &[f64], c: f64) -> [f64; 7] {
    let n = p.len();
    let [xa, xv, xp, z, tc] = x.map(|s| &s[..n]);
    let full = n / 4;
    // Four samples at a time, each running sum in its own four-lane accumulator; two passes of
    // three and four sums (seven at once do not fit the registers).
    type V = [f64; 4];
    #[inline(always)]
    fn q4(p: &[f64], c: f64) -> V {
        [p[0] - c, p[1] - c, p[2] - c, p[3] - c]
    }
    let (mut s0, mut s1, mut s2, mut s3, mut s4, mut s5, mut s6) = (
        [0.0; 4], [0.0; 4], [0.0; 4], [0.0; 4], [0.0; 4], [0.0; 4], [0.0; 4],
    );
    let quads = p
        .chunks_exact(4)
        .zip(xa.chunks_exact(4))
        .zip(xv.chunks_exact(4))
        .zip(xp.chunks_exact(4));
    for (((pm, a), v), y) in quads {
        let q = q4(pm, c);
        for k in 0..4 {
            s0[k] += a[k] * q[k];
            s1[k] += v[k] * q[k];
            s2[k] += y[k] * q[k];
        }
    }
    let quads = p
        .chunks_exact(4)
        .zip(z.chunks_exact(4))
        .zip(tc.chunks_exact(4));
    for ((pm, f), t) in quads {
        let q = q4(pm, c);
        for k in 0..4 {
            s3[k] += q[k] * q[k];
            s4[k] += q[k] * f[k];
            s5[k] += q[k];
            s6[k] += q[k] * t[k];
        }
    }
    let acc = [s0, s1, s2, s3, s4, s5, s6];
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

/// Columns summed per block, in registers.
const BLOCK: usize = 32;

/// `out[j] = Σ_w weights[w] · rows[w · cols + j]` over the windows `w` in order, skipping zero
/// weights (`rows` is `weights.len()` rows of `cols` values; `out` has `cols`).
pub(super) fn weighted_rows(rows: &[f64], cols: usize, weights: &[f64], out: &mut [f64]) {
    with_avx!(weighted_rows_avx, weighted_rows_kernel(rows: &[f64], cols: usize, weights: &[f64], out: &mut [f64]) -> ())
}

#[inline(always)]
fn weighted_rows_kernel(rows: &[f64], cols: usize, weights: &[f64], out: &mut [f64]) {
    let out = &mut out[..cols];
    let full = cols / BLOCK;
    for b in 0..full {
        let j0 = b * BLOCK;
        let mut acc = [0.0f64; BLOCK];
        for (w, &t) in weights.iter().enumerate() {
            if t != 0.0 {
                let row = &rows[w * cols + j0..w * cols + j0 + BLOCK];
                for k in 0..BLOCK {
                    acc[k] += t * row[k];
                }
            }
        }
        out[j0..j0 + BLOCK].copy_from_slice(&acc);
    }
    let j0 = full * BLOCK;
    let tail = &mut out[j0..];
    tail.fill(0.0);
    for (w, &t) in weights.iter().enumerate() {
        if t != 0.0 {
            let row = &rows[w * cols + j0..(w + 1) * cols];
            for (acc, v) in tail.iter_mut().zip(row) {
                *acc += t * v;
            }
        }
    }
}
